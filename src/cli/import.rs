//! `trajbench import compleib`: COMPleib examples (JSON exports) to problem files.

use crate::error::{Error, Result};
use crate::problem::compleib::{Example, DEFAULT_HORIZON, DEFAULT_STEP};
use crate::problem::{gain_file, Problem};
use clap::Args;
use std::fmt::Write as _;
use std::path::PathBuf;

#[derive(Debug, Args)]
pub struct ImportArgs {
    /// The library the files come from: `compleib`.
    #[arg(value_parser = ["compleib"])]
    pub library: String,
    /// Exported examples (NAME.json), one or more.
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
    /// Horizon T of the problem files [s].
    #[arg(long, default_value_t = DEFAULT_HORIZON)]
    pub horizon: f64,
    /// Step h of the problem files [s].
    #[arg(long, default_value_t = DEFAULT_STEP)]
    pub step: f64,
    /// Folder for NAME.toml (and NAME/*.csv for large systems).
    #[arg(long, default_value = ".")]
    pub out: PathBuf,
}

pub fn run(a: &ImportArgs) -> Result<()> {
    std::fs::create_dir_all(&a.out).map_err(|source| Error::Write {
        path: a.out.clone(),
        source,
    })?;
    let single = a.files.len() == 1;
    let mut index = String::from("name,nx,nu,ny,nw,imported,reason\n");
    let mut imported = 0;
    for path in &a.files {
        let e = Example::load(path)?;
        let (nx, nu, ny, nw) = e.sizes();
        match e.ineligible() {
            Some(why) if single => {
                return Err(Error::invalid(
                    path.display().to_string(),
                    "compleib",
                    format!("{} is not importable: {why}", e.name),
                ))
            }
            Some(why) => {
                println!("skipped {:<6} {why}", e.name);
                let _ = writeln!(index, "{},{nx},{nu},{ny},{nw},false,\"{}\"", e.name, why.replace('"', "'"));
                continue;
            }
            None => {}
        }
        let (text, files) = e.problem_file(a.horizon, a.step)?;
        for (name, contents) in &files {
            let p = a.out.join(name);
            if let Some(dir) = p.parent() {
                std::fs::create_dir_all(dir).map_err(|source| Error::Write { path: dir.into(), source })?;
            }
            gain_file::write_atomic(&p, contents.as_bytes())?;
        }
        let target = a.out.join(format!("{}.toml", e.name));
        gain_file::write_atomic(&target, text.as_bytes())?;
        // The file must load: the importer's output is checked like any user's.
        Problem::load(&target)?;
        println!("wrote   {} (nx = {nx}, nu = {nu}, ny = {ny}, starts = {nw})", target.display());
        let _ = writeln!(index, "{},{nx},{nu},{ny},{nw},true,", e.name);
        imported += 1;
    }
    if !single {
        gain_file::write_atomic(&a.out.join("index.csv"), index.as_bytes())?;
        println!(
            "{imported} of {} examples imported; index in {}",
            a.files.len(),
            a.out.join("index.csv").display()
        );
    }
    Ok(())
}
