//! The README's Slurm job-array recipe, run for real on a one-node Slurm
//! (`scripts/slurm-setup.sh`, which `.ci/run` calls): the array's shards merged equal the
//! single run apart from time columns. Skipped, with the reason printed, where no Slurm
//! is up.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The recipe: the first `sh` block of README.md that holds `#SBATCH --array`.
fn readme_recipe() -> String {
    let readme = std::fs::read_to_string(root().join("README.md")).unwrap();
    let start = readme.find("#SBATCH --array").expect("README has a Slurm job-array recipe");
    let open = readme[..start].rfind("```sh").expect("the recipe is in a sh block") + "```sh".len();
    let close = open + readme[open..].find("```").unwrap();
    let lines: Vec<&str> = readme[open..close].lines().map(str::trim_start).collect();
    lines.join("\n").trim().to_string() + "\n"
}

/// runs.csv without its time and checksum columns.
fn rows(path: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let head: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    let drop: Vec<usize> = ["seconds", "checksum"]
        .iter()
        .filter_map(|c| head.iter().position(|h| h == c))
        .collect();
    text.lines()
        .map(|l| {
            l.split(',')
                .enumerate()
                .filter(|(i, _)| !drop.contains(i))
                .map(|(_, v)| v)
                .collect::<Vec<_>>()
                .join(",")
        })
        .collect()
}

fn slurm_up() -> Result<(), String> {
    let out = Command::new("sinfo")
        .args(["-h", "-o", "%t"])
        .output()
        .map_err(|e| format!("no sinfo ({e})"))?;
    let states = String::from_utf8_lossy(&out.stdout);
    if states.lines().any(|s| ["idle", "mix", "alloc"].contains(&s.trim())) {
        Ok(())
    } else {
        Err(format!(
            "no node up (sinfo: {:?}); run scripts/slurm-setup.sh as root",
            states.trim()
        ))
    }
}

#[test]
fn readme_job_array_recipe_merges_into_the_single_run() {
    if let Err(why) = slurm_up() {
        println!("skipped: {why}");
        return;
    }
    let dir = std::env::temp_dir().join(format!("trajbench-slurm-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.join("problems")).unwrap();
    // Table I made small: 10 starts, h = 0.05 (the recipe's problem path kept).
    let text = std::fs::read_to_string(root().join("problems/paper-table1.toml")).unwrap();
    let text = text
        .replacen("spacing = 0.5", "spacing = 2.0", 1)
        .replacen("step = 0.01", "step = 0.05", 1);
    std::fs::write(dir.join("problems/paper-table1.toml"), text).unwrap();
    let bin = env!("CARGO_BIN_EXE_trajbench");
    let recipe = readme_recipe();
    assert!(recipe.contains("--array=0-15") && recipe.contains("/16"), "{recipe}");
    let merge_line = recipe
        .lines()
        .find_map(|l| l.strip_prefix("# afterwards: "))
        .expect("the recipe says how to merge")
        .replacen("trajbench ", &format!("{bin} "), 1);
    // Four shards instead of sixteen, this build's binary, no more CPUs per task than the
    // node has (an unsatisfiable request would be refused at submission).
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get()).min(2);
    let script = recipe
        .replace("--array=0-15", "--array=0-3")
        .replace("--cpus-per-task=2", &format!("--cpus-per-task={cpus}"))
        .replace("/16", "/4")
        .replace("trajbench sweep", &format!("{bin} sweep"));
    std::fs::write(dir.join("job.sh"), &script).unwrap();
    let mut job = Command::new("sbatch")
        .args([
            "--wait",
            "--chdir",
            &dir.display().to_string(),
            "--output",
            "slurm-%A_%a.out",
            "job.sh",
        ])
        .current_dir(&dir)
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = job.try_wait().unwrap() {
            break s;
        }
        if t0.elapsed() > Duration::from_secs(600) {
            let _ = job.kill();
            let _ = Command::new("scancel").args(["--name", "job.sh"]).status();
            panic!("the job array did not finish in 600 s");
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    let logs: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with("slurm-"))
        .map(|e| std::fs::read_to_string(e.path()).unwrap_or_default())
        .collect();
    assert!(status.success(), "sbatch --wait: {status}; logs: {logs:?}");
    assert_eq!(logs.len(), 4, "one log per array task");
    let merged = Command::new("sh").args(["-c", &merge_line]).current_dir(&dir).output().unwrap();
    assert!(merged.status.success(), "{}", String::from_utf8_lossy(&merged.stderr));
    let single = Command::new(bin)
        .args(["sweep", "problems/paper-table1.toml", "--out", "single"])
        .current_dir(&dir)
        .output()
        .unwrap();
    assert!(single.status.success(), "{}", String::from_utf8_lossy(&single.stderr));
    let (a, b) = (rows(&dir.join("single/runs.csv")), rows(&dir.join("sweeps/all/runs.csv")));
    assert_eq!(a.len(), 21, "header + 10 starts x 2 methods");
    assert_eq!(a, b);
    println!("Slurm job array of 4 shards merged equals the single run ({} rows)", a.len() - 1);
}
