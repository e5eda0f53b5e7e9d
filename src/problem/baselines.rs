//! Reference figures from `baselines/*.csv` (section, quantity, method, value, unit, source).

use crate::error::{Error, Result};
use std::path::Path;

/// One reference figure.
#[derive(Clone, Debug, PartialEq, serde::Deserialize)]
pub struct Baseline {
    pub section: String,
    pub quantity: String,
    pub method: String,
    pub value: f64,
    pub unit: String,
    pub source: String,
}

/// A baseline file's figures.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Baselines(pub Vec<Baseline>);

/// The paper's figures (`baselines/paper.csv`), built into the binary so that a command
/// run from any folder finds them.
pub const PAPER_CSV: &str = include_str!("../../baselines/paper.csv");

/// The `--baselines` default: the repository's file, or the built-in copy of it.
pub const PAPER_PATH: &str = "baselines/paper.csv";

impl Baselines {
    /// Reads a baseline CSV; every row must have the six columns and a finite value.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|source| Error::Io { path: path.into(), source })?;
        Self::parse(&text, path)
    }

    /// The paper's figures, from the built-in copy of `baselines/paper.csv`.
    pub fn paper() -> Result<Self> {
        Self::parse(PAPER_CSV, Path::new(PAPER_PATH))
    }

    /// [`Baselines::load`], except that the default path [`PAPER_PATH`], when it is not
    /// there (a command run outside the repository), gives the built-in copy.
    pub fn load_or_paper(path: &Path) -> Result<Self> {
        if path == Path::new(PAPER_PATH) && !path.exists() {
            return Self::paper();
        }
        Self::load(path)
    }

    /// Baselines from CSV text; `path` names it in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Self> {
        let mut rows = Vec::new();
        for (i, r) in csv::Reader::from_reader(text.as_bytes()).deserialize::<Baseline>().enumerate() {
            let b = r.map_err(|e| Error::Parse {
                path: path.into(),
                message: format!("row {}: {e}", i + 2),
            })?;
            if !b.value.is_finite() {
                return Err(Error::invalid(
                    path.display().to_string(),
                    format!("row {} value", i + 2),
                    "expected a finite number",
                ));
            }
            rows.push(b);
        }
        Ok(Baselines(rows))
    }

    /// The figure for (section, quantity, method), if the file has it.
    pub fn get(&self, section: &str, quantity: &str, method: &str) -> Option<f64> {
        self.0
            .iter()
            .find(|b| b.section == section && b.quantity == quantity && b.method == method)
            .map(|b| b.value)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_built_in_copy_is_the_file() {
        let file = Baselines::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join(PAPER_PATH)).unwrap();
        assert_eq!(Baselines::paper().unwrap(), file);
        assert!(!file.0.is_empty());
    }

    #[test]
    fn bundled_paper_figures_load() {
        let b = Baselines::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("baselines/paper.csv")).unwrap();
        assert_eq!(b.get("IV-A", "median_iterations", "bb"), Some(184.0));
        assert_eq!(b.get("IV-C", "cost", "feedback_bfgs"), Some(11.13));
        assert_eq!(b.get("IV-A", "nothing", "bb"), None);
    }
}
