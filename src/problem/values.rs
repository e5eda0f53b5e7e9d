//! Numbers, vectors and matrices as a problem file writes them, checked into
//! [`ColMat`]s and [`SymWeight`]s with errors that name the file, the key and what was
//! expected.
//!
//! A matrix key takes rows of numbers (`[[1, 2], [3, 4]]`) or a file beside the problem
//! file: `{ file = "A.csv" }` (comma-separated rows, no header) or `{ file = "A.npy" }`
//! (NumPy's format, float64, C or Fortran order, read with the `npyz` crate). A square
//! weight also takes a number (`c I`), a list (the diagonal) or a factor,
//! `{ factor = F }` for `W = F' F` (any of the matrix forms; positive semidefinite by
//! construction and evaluated as `|F e|^2`, which keeps `C1' C1` of a wide output
//! cheap).

use crate::error::{Error, Result};
use crate::linalg::{ColMat, SymWeight};
use std::path::{Path, PathBuf};

/// Where values come from: the file's name (for messages) and its folder (for the
/// files it names).
#[derive(Clone, Copy, Debug)]
pub struct Ctx<'a> {
    pub source: &'a str,
    pub base: &'a Path,
}

impl Ctx<'_> {
    /// An [`Error::Invalid`] naming this file and `field`.
    pub fn bad(&self, field: &str, message: impl Into<String>) -> Error {
        Error::invalid(self.source, field, message)
    }
}

/// A TOML number (integer or float).
pub fn number(v: &toml::Value) -> Option<f64> {
    match v {
        toml::Value::Float(x) => Some(*x),
        toml::Value::Integer(i) => Some(*i as f64),
        _ => None,
    }
}

/// Largest matrix a file may hold (entries), so that a typo cannot ask for terabytes.
pub const MAX_ENTRIES: usize = 50_000_000;

/// `{ file = "..." }`: the path (relative to the problem file) when `v` is such a table.
fn file_of(ctx: Ctx<'_>, v: &toml::Value, field: &str) -> Result<Option<PathBuf>> {
    let toml::Value::Table(t) = v else { return Ok(None) };
    if t.contains_key("factor") {
        return Ok(None);
    }
    match (t.get("file"), t.len()) {
        (Some(toml::Value::String(p)), 1) => Ok(Some(ctx.base.join(p))),
        _ => Err(ctx.bad(
            field,
            format!(
                "expected rows of numbers or {{ file = \"NAME.csv\" or \"NAME.npy\" }}, found a table with keys {:?}",
                t.keys().collect::<Vec<_>>()
            ),
        )),
    }
}

/// A matrix of any shape: rows of numbers or a file.
pub fn any_matrix(ctx: Ctx<'_>, v: &toml::Value, field: &str) -> Result<ColMat> {
    if let Some(path) = file_of(ctx, v, field)? {
        return read_file(&path, ctx, field);
    }
    let expected = "expected rows of numbers (a list of lists) or { file = \"NAME.csv\" }";
    let toml::Value::Array(rows) = v else {
        return Err(ctx.bad(field, format!("{expected}, found {}", v.type_str())));
    };
    let mut data: Vec<Vec<f64>> = Vec::with_capacity(rows.len());
    for (i, row) in rows.iter().enumerate() {
        let toml::Value::Array(row) = row else {
            return Err(ctx.bad(field, format!("{expected}, found a {} in row {}", row.type_str(), i + 1)));
        };
        let vals = row
            .iter()
            .map(|x| {
                finite(
                    ctx,
                    field,
                    number(x).ok_or_else(|| ctx.bad(field, format!("{expected}, found a {} in row {}", x.type_str(), i + 1)))?,
                )
            })
            .collect::<Result<Vec<f64>>>()?;
        if let Some(first) = data.first() {
            if first.len() != vals.len() {
                return Err(ctx.bad(
                    field,
                    format!(
                        "expected every row to have {} numbers, row {} has {}",
                        first.len(),
                        i + 1,
                        vals.len()
                    ),
                ));
            }
        }
        data.push(vals);
    }
    let (r, c) = (data.len(), data.first().map_or(0, Vec::len));
    Ok(ColMat::from_fn(r, c, |i, j| data[i][j]))
}

/// A matrix that must be `rows x cols`.
pub fn matrix_shaped(ctx: Ctx<'_>, v: &toml::Value, field: &str, rows: usize, cols: usize) -> Result<ColMat> {
    let m = any_matrix(ctx, v, field)?;
    if (m.rows, m.cols) != (rows, cols) {
        return Err(ctx.bad(field, format!("expected a {rows}x{cols} matrix, found {}x{}", m.rows, m.cols)));
    }
    Ok(m)
}

/// A vector of `n` numbers: a list, or a file holding one row or one column.
pub fn vector(ctx: Ctx<'_>, v: &toml::Value, field: &str, n: usize) -> Result<Vec<f64>> {
    if let Some(path) = file_of(ctx, v, field)? {
        let m = read_file(&path, ctx, field)?;
        if m.rows.min(m.cols) != 1 && m.data.len() != n {
            return Err(ctx.bad(
                field,
                format!("expected {n} numbers (one row or one column), found a {}x{} matrix", m.rows, m.cols),
            ));
        }
        if m.data.len() != n {
            return Err(ctx.bad(field, format!("expected {n} numbers, found {}", m.data.len())));
        }
        return Ok(m.data);
    }
    let toml::Value::Array(items) = v else {
        return Err(ctx.bad(field, format!("expected a list of {n} numbers, found {}", v.type_str())));
    };
    if items.len() != n {
        return Err(ctx.bad(field, format!("expected a list of {n} numbers, found {}", items.len())));
    }
    items
        .iter()
        .map(|x| {
            let x = number(x).ok_or_else(|| ctx.bad(field, format!("expected numbers, found a {}", x.type_str())))?;
            finite(ctx, field, x)
        })
        .collect()
}

fn finite(ctx: Ctx<'_>, field: &str, x: f64) -> Result<f64> {
    if x.is_finite() {
        Ok(x)
    } else {
        Err(ctx.bad(field, format!("expected finite numbers, found {x}")))
    }
}

/// A square `n x n` matrix: a number (times I), a list of n numbers (the diagonal), n rows
/// of n numbers, or a file.
pub fn square(ctx: Ctx<'_>, v: &toml::Value, field: &str, n: usize) -> Result<ColMat> {
    let expected = format!("expected a number, a list of {n} numbers (diagonal) or {n} rows of {n} numbers");
    if let Some(c) = number(v) {
        let c = finite(ctx, field, c)?;
        return Ok(ColMat::from_fn(n, n, |i, j| if i == j { c } else { 0.0 }));
    }
    if file_of(ctx, v, field)?.is_some() {
        return matrix_shaped(ctx, v, field, n, n);
    }
    let toml::Value::Array(items) = v else {
        return Err(ctx.bad(field, format!("{expected}, found {}", v.type_str())));
    };
    if !items.is_empty() && items.iter().all(|x| number(x).is_some()) {
        if items.len() != n {
            return Err(ctx.bad(field, format!("{expected}, found a list of {} numbers", items.len())));
        }
        let d: Vec<f64> = items
            .iter()
            .map(|x| finite(ctx, field, number(x).unwrap_or(f64::NAN)))
            .collect::<Result<_>>()?;
        return Ok(ColMat::from_fn(n, n, |i, j| if i == j { d[i] } else { 0.0 }));
    }
    if items.len() != n {
        return Err(ctx.bad(field, format!("{expected}, found {} rows", items.len())));
    }
    let mut m = ColMat::zeros(n, n);
    for (i, row) in items.iter().enumerate() {
        let toml::Value::Array(row) = row else {
            return Err(ctx.bad(field, format!("{expected}, found a {} in row {}", row.type_str(), i + 1)));
        };
        if row.len() != n {
            return Err(ctx.bad(field, format!("{expected}, found {} numbers in row {}", row.len(), i + 1)));
        }
        for (j, x) in row.iter().enumerate() {
            let x = number(x).ok_or_else(|| ctx.bad(field, format!("{expected}, found a {} in row {}", x.type_str(), i + 1)))?;
            m.set(i, j, finite(ctx, field, x)?);
        }
    }
    Ok(m)
}

/// A symmetric weight of dimension `n`, positive semidefinite (or definite with
/// `definite`): any form of [`square`], or `{ factor = F }` with `F` of `n` columns.
pub fn weight(ctx: Ctx<'_>, v: &toml::Value, field: &str, n: usize, definite: bool) -> Result<SymWeight> {
    if let toml::Value::Table(t) = v {
        if let Some(f) = t.get("factor") {
            if t.len() != 1 {
                return Err(ctx.bad(field, "expected { factor = F } alone (W = F' F)"));
            }
            let f = any_matrix(ctx, f, &format!("{field}.factor"))?;
            if f.cols != n {
                return Err(ctx.bad(
                    &format!("{field}.factor"),
                    format!(
                        "expected a factor with {n} columns (W = F' F is {n}x{n}), found {}x{}",
                        f.rows, f.cols
                    ),
                ));
            }
            return SymWeight::from_factor(f, definite).map_err(|d| ctx.bad(field, d.to_string()));
        }
    }
    let m = square(ctx, v, field, n)?;
    SymWeight::from_matrix(m, definite).map_err(|d| ctx.bad(field, d.to_string()))
}

/// Reads a CSV or NPY matrix file.
fn read_file(path: &Path, ctx: Ctx<'_>, field: &str) -> Result<ColMat> {
    let name = path.display().to_string();
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
    if !matches!(ext.as_str(), "npy" | "csv" | "txt") {
        return Err(ctx.bad(field, format!("{name}: expected a .csv or .npy file, found extension `{ext}`")));
    }
    let bytes = std::fs::read(path).map_err(|e| ctx.bad(field, format!("{name}: cannot read file: {e}")))?;
    if ext == "npy" {
        read_npy(&bytes, &name)
    } else {
        read_csv(&bytes, &name)
    }
}

/// A comma-separated matrix of any shape (no header, every row as long as the first).
pub fn read_csv(bytes: &[u8], name: &str) -> Result<ColMat> {
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(false)
        .trim(csv::Trim::All)
        .flexible(true)
        .from_reader(bytes);
    let mut rows: Vec<Vec<f64>> = Vec::new();
    let mut entries = 0usize;
    for (i, record) in reader.records().enumerate() {
        let record = record.map_err(|e| Error::invalid(name, format!("row {}", i + 1), e.to_string()))?;
        if record.len() == 1 && record[0].is_empty() {
            continue;
        }
        let row: Vec<f64> = record
            .iter()
            .enumerate()
            .map(|(j, f)| {
                let v: f64 = f.parse().map_err(|_| {
                    Error::invalid(
                        name,
                        format!("row {}, column {}", rows.len() + 1, j + 1),
                        format!("expected a number, found `{f}`"),
                    )
                })?;
                if !v.is_finite() {
                    return Err(Error::invalid(
                        name,
                        format!("row {}, column {}", rows.len() + 1, j + 1),
                        format!("expected a finite number, found {f}"),
                    ));
                }
                Ok(v)
            })
            .collect::<Result<_>>()?;
        if let Some(first) = rows.first() {
            if first.len() != row.len() {
                return Err(Error::shape(
                    format!("{name}: row {}", rows.len() + 1),
                    format!("{} columns (as row 1)", first.len()),
                    format!("{} columns", row.len()),
                ));
            }
        }
        entries += row.len();
        if entries > MAX_ENTRIES {
            return Err(Error::invalid(name, "size", format!("expected at most {MAX_ENTRIES} numbers")));
        }
        rows.push(row);
    }
    let (r, c) = (rows.len(), rows.first().map_or(0, Vec::len));
    Ok(ColMat::from_fn(r, c, |i, j| rows[i][j]))
}

/// A NumPy `.npy` array of float64, one or two dimensions (a vector is one column).
pub fn read_npy(bytes: &[u8], name: &str) -> Result<ColMat> {
    let bad = |m: String| Error::invalid(name, "npy", m);
    let npy = npyz::NpyFile::new(bytes).map_err(|e| bad(format!("not a readable .npy file: {e}")))?;
    let shape: Vec<u64> = npy.shape().to_vec();
    let order = npy.order();
    let (rows, cols) = match shape.as_slice() {
        [n] => (*n as usize, 1),
        [r, c] => (*r as usize, *c as usize),
        other => return Err(bad(format!("expected a 1- or 2-dimensional array, found shape {other:?}"))),
    };
    if rows.saturating_mul(cols) > MAX_ENTRIES {
        return Err(bad(format!("expected at most {MAX_ENTRIES} numbers, found shape {shape:?}")));
    }
    let dtype = npy.dtype();
    let data: Vec<f64> = npy
        .into_vec::<f64>()
        .map_err(|e| bad(format!("expected a float64 array, found dtype {dtype:?} ({e})")))?;
    if let Some(x) = data.iter().find(|x| !x.is_finite()) {
        return Err(bad(format!("expected finite numbers, found {x}")));
    }
    Ok(match order {
        npyz::Order::Fortran => ColMat { rows, cols, data },
        npyz::Order::C => ColMat::from_fn(rows, cols, |i, j| data[i * cols + j]),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ctx() -> Ctx<'static> {
        Ctx {
            source: "p.toml",
            base: Path::new("/nonexistent"),
        }
    }

    fn val(text: &str) -> toml::Value {
        toml::from_str::<toml::Table>(&format!("v = {text}")).unwrap()["v"].clone()
    }

    #[test]
    fn matrices_in_every_form() {
        let m = any_matrix(ctx(), &val("[[1, 2, 3], [4, 5, 6.5]]"), "plant.a").unwrap();
        assert_eq!((m.rows, m.cols, m.get(1, 2)), (2, 3, 6.5));
        let e = any_matrix(ctx(), &val("[[1, 2], [3]]"), "plant.a").unwrap_err().to_string();
        assert!(e.contains("p.toml: plant.a:") && e.contains("row 2 has 1"), "{e}");
        let e = matrix_shaped(ctx(), &val("[[1, 2]]"), "plant.b", 2, 2).unwrap_err().to_string();
        assert!(e.contains("expected a 2x2 matrix, found 1x2"), "{e}");
        assert_eq!(square(ctx(), &val("2"), "cost.state", 2).unwrap().data, vec![2.0, 0.0, 0.0, 2.0]);
        assert_eq!(
            square(ctx(), &val("[1, 3]"), "cost.state", 2).unwrap().data,
            vec![1.0, 0.0, 0.0, 3.0]
        );
        let w = weight(ctx(), &val("{ factor = [[1, 2]] }"), "cost.state", 2, false).unwrap();
        assert_eq!(w.to_dense().data, vec![1.0, 2.0, 2.0, 4.0]);
        let e = weight(ctx(), &val("{ factor = [[1, 2, 3]] }"), "cost.state", 2, false)
            .unwrap_err()
            .to_string();
        assert!(e.contains("cost.state.factor") && e.contains("2 columns"), "{e}");
        let e = any_matrix(ctx(), &val("{ file = \"nope.csv\" }"), "plant.a")
            .unwrap_err()
            .to_string();
        assert!(e.contains("nope.csv") && e.contains("cannot read"), "{e}");
        let e = any_matrix(ctx(), &val("{ path = \"a.csv\" }"), "plant.a").unwrap_err().to_string();
        assert!(e.contains("plant.a") && e.contains("file"), "{e}");
        assert_eq!(vector(ctx(), &val("[1, 2]"), "plant.x_e", 2).unwrap(), vec![1.0, 2.0]);
        assert!(vector(ctx(), &val("[1, nan]"), "plant.x_e", 2).is_err());
    }

    #[test]
    fn csv_and_npy_files() {
        let m = read_csv(b"1, 2\n3,4e-1\n\n", "a.csv").unwrap();
        assert_eq!(m.data, vec![1.0, 3.0, 2.0, 0.4]);
        let e = read_csv(b"1,2\n3\n", "a.csv").unwrap_err().to_string();
        assert!(e.contains("a.csv: row 2") && e.contains("2 columns"), "{e}");
        // A C-order 2x3 float64 array written by NumPy's format, version 1.0.
        let mut npy = Vec::new();
        let header = "{'descr': '<f8', 'fortran_order': False, 'shape': (2, 3), }";
        let mut h = header.to_string();
        while !(10 + h.len() + 1).is_multiple_of(64) {
            h.push(' ');
        }
        h.push('\n');
        npy.extend_from_slice(b"\x93NUMPY\x01\x00");
        npy.extend_from_slice(&(h.len() as u16).to_le_bytes());
        npy.extend_from_slice(h.as_bytes());
        for v in [1.0f64, 2.0, 3.0, 4.0, 5.0, 6.0] {
            npy.extend_from_slice(&v.to_le_bytes());
        }
        let m = read_npy(&npy, "a.npy").unwrap();
        assert_eq!((m.rows, m.cols), (2, 3));
        assert_eq!(m.get(0, 2), 3.0);
        assert_eq!(m.get(1, 0), 4.0);
        assert!(read_npy(b"not npy", "a.npy").unwrap_err().to_string().contains("a.npy"));
    }
}
