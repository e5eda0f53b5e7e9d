//! Atomic run folders: a command writes into a fresh sibling of its `--out` folder and
//! swaps it in when the run is complete, so `--out` holds one whole run (the new one or
//! the previous one), never a mix. Every file of a run can name the run by its id.

use crate::error::{Error, Result};
use std::path::{Path, PathBuf};

/// A run being written.
pub(crate) struct RunFolder {
    target: PathBuf,
    work: PathBuf,
    committed: bool,
    /// `<unix milliseconds>-<process id>`: unique per run on a machine, sortable by time.
    pub id: String,
}

fn write_err(path: &Path) -> impl FnOnce(std::io::Error) -> Error + '_ {
    move |source| Error::Write { path: path.into(), source }
}

/// The first entry of the folder `target` (if it exists) that is none of `known`
/// (`name*` matches a prefix), in name order.
pub fn foreign_entry(target: &Path, known: &[&str]) -> Result<Option<String>> {
    if !target.exists() {
        return Ok(None);
    }
    let entries = std::fs::read_dir(target).map_err(|source| Error::Io {
        path: target.into(),
        source,
    })?;
    let mut names: Vec<String> = entries.flatten().map(|e| e.file_name().to_string_lossy().to_string()).collect();
    names.sort();
    Ok(names.into_iter().find(|name| {
        !known
            .iter()
            .any(|k| k.strip_suffix('*').map_or(k == name, |prefix| name.starts_with(prefix)))
    }))
}

impl RunFolder {
    /// Prepares a run of `target`: refuses a target that holds anything but the entries
    /// `known` (what the command writes; `name*` matches a prefix), so that replacing it
    /// loses nothing else.
    pub fn create(target: &Path, known: &[&str]) -> Result<Self> {
        if let Some(name) = foreign_entry(target, known)? {
            return Err(Error::invalid(
                target.display().to_string(),
                "--out",
                format!(
                    "the folder holds `{name}`, which this command did not write; a run replaces its whole folder, so \
                     choose a new or empty folder (this command writes {})",
                    known.join(", ")
                ),
            ));
        }
        let millis = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_millis());
        let id = format!("{millis}-{}", std::process::id());
        let name = target.file_name().map_or("run".into(), |n| n.to_string_lossy().to_string());
        let parent = target.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
        std::fs::create_dir_all(parent).map_err(write_err(parent))?;
        let work = parent.join(format!(".{name}.partial-{id}"));
        std::fs::create_dir_all(&work).map_err(write_err(&work))?;
        Ok(RunFolder {
            target: target.into(),
            work,
            committed: false,
            id,
        })
    }

    /// Where the run's files go until [`RunFolder::commit`].
    pub fn path(&self) -> &Path {
        &self.work
    }

    /// Swaps the finished run in for the previous one (two renames: the old folder
    /// aside, the new one in place; then the old one removed).
    pub fn commit(mut self) -> Result<PathBuf> {
        let aside = self.work.with_file_name(
            self.work
                .file_name()
                .map_or("run".into(), |n| n.to_string_lossy().replace(".partial-", ".previous-")),
        );
        let had = self.target.exists();
        if had {
            std::fs::rename(&self.target, &aside).map_err(write_err(&self.target))?;
        }
        std::fs::rename(&self.work, &self.target).map_err(write_err(&self.target))?;
        self.committed = true;
        if had {
            std::fs::remove_dir_all(&aside).map_err(write_err(&aside))?;
        }
        Ok(self.target.clone())
    }
}

impl Drop for RunFolder {
    /// A run that failed before its commit leaves the previous folder as it was; its own
    /// files (a log with rows, say) stay in the partial folder, which is named, or are
    /// removed when they hold nothing (no files, or headers only).
    fn drop(&mut self) {
        if self.committed {
            return;
        }
        // Nothing of value: no files, or only headers (a log that never got a row).
        let worthless = std::fs::read_dir(&self.work).map_or(true, |d| {
            d.flatten()
                .all(|e| std::fs::read_to_string(e.path()).is_ok_and(|text| text.lines().count() <= 1))
        });
        if worthless {
            let _ = std::fs::remove_dir_all(&self.work);
        } else {
            eprintln!(
                "note: the unfinished run's files are in {}; {} is unchanged",
                self.work.display(),
                self.target.display()
            );
        }
    }
}
