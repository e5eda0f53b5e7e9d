//! Gain files: plain comma-separated numbers, one row per input (2nN rows of 3nN
//! columns), no header. Mask files have the same shape with entries 0 or 1.

use crate::error::{Error, Result};
use crate::linalg::ColMat;
use std::io::Write;
use std::path::Path;

/// Reads a `rows x cols` matrix of finite numbers.
pub fn read_matrix(path: &Path, rows: usize, cols: usize) -> Result<ColMat> {
    let text = std::fs::read_to_string(path).map_err(|source| Error::Io { path: path.into(), source })?;
    parse_matrix(&text, &path.display().to_string(), rows, cols)
}

/// Parses the gain-file format from text; `source` names it in errors.
pub fn parse_matrix(text: &str, source: &str, rows: usize, cols: usize) -> Result<ColMat> {
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(false)
        .trim(csv::Trim::All)
        .flexible(true)
        .from_reader(text.as_bytes());
    let mut m = ColMat::zeros(rows, cols);
    let mut count = 0;
    for (i, record) in reader.records().enumerate() {
        let record = record.map_err(|e| Error::invalid(source, format!("row {}", i + 1), e.to_string()))?;
        if record.len() == 1 && record[0].is_empty() {
            continue;
        }
        if count >= rows {
            return Err(Error::shape(
                format!("{source}: gain"),
                format!("{rows} rows of {cols} columns"),
                format!("more than {rows} rows"),
            ));
        }
        if record.len() != cols {
            return Err(Error::shape(
                format!("{source}: row {} (a gain here is {rows} rows of {cols} columns)", count + 1),
                format!("{cols} columns"),
                format!("{} columns", record.len()),
            ));
        }
        for (j, field) in record.iter().enumerate() {
            let v: f64 = field.parse().map_err(|_| {
                Error::invalid(
                    source,
                    format!("row {}, column {}", count + 1, j + 1),
                    format!("expected a number, found `{field}`"),
                )
            })?;
            if !v.is_finite() {
                return Err(Error::invalid(
                    source,
                    format!("row {}, column {}", count + 1, j + 1),
                    format!("expected a finite number, found {field}"),
                ));
            }
            m.set(count, j, v);
        }
        count += 1;
    }
    if count != rows {
        return Err(Error::shape(
            format!("{source}: gain"),
            format!("{rows} rows of {cols} columns"),
            format!("{count} rows"),
        ));
    }
    Ok(m)
}

/// Reads a 0/1 mask (true = free entry), column-major like a gain.
pub fn read_mask(path: &Path, rows: usize, cols: usize) -> Result<Vec<bool>> {
    let m = read_matrix(path, rows, cols)?;
    m.data
        .iter()
        .enumerate()
        .map(|(idx, &v)| match v {
            0.0 => Ok(false),
            1.0 => Ok(true),
            other => Err(Error::invalid(
                path.display().to_string(),
                format!("row {}, column {}", idx % rows + 1, idx / rows + 1),
                format!("expected 0 or 1, found {other}"),
            )),
        })
        .collect()
}

/// Formats a matrix in the gain-file format (shortest round-trip representation).
pub fn format_matrix(m: &ColMat) -> String {
    let mut s = String::new();
    for i in 0..m.rows {
        let row: Vec<String> = (0..m.cols).map(|j| format!("{:?}", m.get(i, j))).collect();
        s.push_str(&row.join(","));
        s.push('\n');
    }
    s
}

/// Writes a matrix atomically (temporary file in the same folder, then rename).
pub fn write_matrix(path: &Path, m: &ColMat) -> Result<()> {
    write_atomic(path, format_matrix(m).as_bytes())
}

/// Removes the file `path` when it exists (a file left by an earlier run that this one
/// has nothing for).
pub fn remove_if_present(path: &Path) -> Result<()> {
    match std::fs::remove_file(path) {
        Err(source) if source.kind() != std::io::ErrorKind::NotFound => Err(Error::Write { path: path.into(), source }),
        _ => Ok(()),
    }
}

/// Writes bytes to `path` through a temporary file and a rename, so a reader never
/// sees half a file.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let err = |source| Error::Write { path: path.into(), source };
    let tmp = path.with_extension(format!("{}.tmp", path.extension().and_then(|e| e.to_str()).unwrap_or("")));
    let mut f = std::fs::File::create(&tmp).map_err(err)?;
    f.write_all(bytes).map_err(err)?;
    f.sync_all().map_err(err)?;
    std::fs::rename(&tmp, path).map_err(err)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_and_reports_shapes() {
        let m = ColMat::from_fn(2, 3, |i, j| i as f64 * 0.1 - j as f64 / 3.0);
        let text = format_matrix(&m);
        assert_eq!(parse_matrix(&text, "g.csv", 2, 3).unwrap(), m);
        let e = parse_matrix(&text, "g.csv", 3, 3).unwrap_err().to_string();
        assert!(e.contains("expected 3 rows of 3 columns, found 2 rows"), "{e}");
        let e = parse_matrix("1,2\n3,4,5\n", "g.csv", 2, 2).unwrap_err().to_string();
        assert!(e.contains("row 2") && e.contains("expected 2 columns, found 3 columns"), "{e}");
        let e = parse_matrix("1,x\n", "g.csv", 1, 2).unwrap_err().to_string();
        assert!(e.contains("row 1, column 2") && e.contains("`x`"), "{e}");
        assert!(parse_matrix("1,inf\n", "g.csv", 1, 2).is_err());
        assert!(parse_matrix("1,NaN\n", "g.csv", 1, 2).is_err());
    }
}
