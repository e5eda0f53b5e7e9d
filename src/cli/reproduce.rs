//! `trajbench reproduce`: loads the bundled problems, runs the reproduction's studies
//! and renders the report.

use super::run_folder::RunFolder;
use crate::error::{Error, Result};
use crate::problem::Problem;
use crate::report::{render, splice_headline, Baselines, Rendering};
use crate::studies::reproduction::{run as run_studies, Inputs, Sizes};
use clap::Args;
use std::path::{Path, PathBuf};

#[derive(Debug, Args)]
pub struct ReproduceArgs {
    /// Output folder for README.md and the figures.
    #[arg(long, default_value = "reports")]
    pub out: PathBuf,
    /// The reduced run (8 Table I starts, shorter iteration caps, 40 robustness trials,
    /// six COMPleib systems).
    #[arg(long)]
    pub quick: bool,
    /// Folder with the bundled problem files.
    #[arg(long, default_value = "problems")]
    pub problems: PathBuf,
    /// The paper's figures.
    #[arg(long, default_value = "baselines/paper.csv")]
    pub baselines: PathBuf,
    /// README whose headline block (between `<!-- headline:start -->` and
    /// `<!-- headline:end -->`) is replaced; default: ./README.md when --out is `reports`.
    #[arg(long)]
    pub readme: Option<PathBuf>,
}

/// What a report folder holds (its top level), so that a rerun may replace it.
const REPORT_ENTRIES: [&str; 11] = [
    "README.md",
    "headline.md",
    "table1",
    "table1-tight",
    "fig1",
    "ivc",
    "robustness",
    "compleib",
    "convergence-*",
    "scaling.svg",
    "scaling.csv",
];

/// The quick run's COMPleib systems: small ones from each family.
pub const QUICK_COMPLEIB: [&str; 6] = ["AC15", "DIS1", "HE1", "NN2", "REA1", "WEC1"];

/// The COMPleib problem files of `dir` (the quick run: [`QUICK_COMPLEIB`]), by name.
fn compleib_problems(dir: &Path, quick: bool) -> Result<Vec<Problem>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|source| Error::Io { path: dir.into(), source })?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .filter(|p| !quick || p.file_stem().is_some_and(|n| QUICK_COMPLEIB.iter().any(|q| n == *q)))
        .collect();
    files.sort();
    files.iter().map(Problem::load).collect()
}

pub fn run(a: &ReproduceArgs) -> Result<()> {
    let command = format!("trajbench reproduce{}", if a.quick { " --quick" } else { "" });
    let load = |name: &str| Problem::load(a.problems.join(name));
    let baselines = Baselines::load_or_paper(&a.baselines)?;
    let inputs = Inputs {
        table1: load("paper-table1.toml")?,
        figure1: load("paper-fig1.toml")?,
        ivc: load("paper-openloop.toml")?,
        compleib: compleib_problems(&a.problems.join("compleib"), a.quick)?,
        baselines: baselines.clone(),
    };
    let readme = a.readme.clone().or_else(|| {
        (a.out == Path::new("reports"))
            .then(|| PathBuf::from("README.md"))
            .filter(|p| p.exists())
    });
    // The report is rendered into a partial sibling and swapped in whole.
    let run = RunFolder::create(&a.out, &REPORT_ENTRIES)?;
    let o = Rendering {
        out: run.path().to_path_buf(),
        command,
        readme: None,
    };
    let t0 = std::time::Instant::now();
    let r = run_studies(&inputs, Sizes::new(a.quick), &|what| {
        eprintln!("[{:6.1} s] {what}", t0.elapsed().as_secs_f64())
    })?;
    render(&r, &baselines, &o)?;
    let headline = std::fs::read_to_string(o.out.join("headline.md")).map_err(|source| Error::Io {
        path: o.out.join("headline.md"),
        source,
    })?;
    run.commit()?;
    if let Some(readme) = &readme {
        splice_headline(readme, &headline)?;
    }
    println!("wrote {}/README.md in {:.1} s", a.out.display(), t0.elapsed().as_secs_f64());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::REPORT_ENTRIES;
    use crate::cli::run_folder::foreign_entry;
    use std::path::Path;

    /// `reproduce` replaces `reports/` whole and refuses a folder holding anything it does
    /// not write, so the bundled `reports/` must hold its entries only: a file another
    /// script wrote there would make the README's main command fail on a fresh clone.
    #[test]
    fn the_bundled_reports_folder_is_one_reproduce_may_replace() {
        let reports = Path::new(env!("CARGO_MANIFEST_DIR")).join("reports");
        assert!(reports.is_dir());
        assert_eq!(foreign_entry(&reports, &REPORT_ENTRIES).unwrap(), None);
        let dir = std::env::temp_dir().join(format!("trajbench-foreign-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        for name in ["convergence-ivc.svg", "notes.md"] {
            std::fs::write(dir.join(name), "").unwrap();
        }
        assert_eq!(foreign_entry(&dir, &["convergence-*"]).unwrap().as_deref(), Some("notes.md"));
        assert_eq!(foreign_entry(&dir, &["convergence-*", "notes.md"]).unwrap(), None);
        assert_eq!(foreign_entry(&dir.join("absent"), &[]).unwrap(), None);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
