//! The Slurm array job of a sweep: `DIR/sweep.sbatch` (one array task per trial, each running
//! `swarmlab sweep run-one DIR INDEX`) and its submission with `sbatch`.

use std::path::{Path, PathBuf};

use super::spec::SweepSpec;
use super::SweepError;

/// An `--slurm-opt` as an `#SBATCH` line: `--time=00:10:00`, or `time=00:10:00` (dashes added).
pub fn option_line(opt: &str) -> Result<String, SweepError> {
    let o = opt.trim();
    let bad = || SweepError::SlurmOpt(opt.to_string());
    if o.is_empty() || o.contains(['\n', '\r']) || o == "-" || o == "--" {
        return Err(bad());
    }
    let o = if o.starts_with('-') {
        o.to_string()
    } else {
        format!("--{o}")
    };
    let name = o.trim_start_matches('-');
    if name.starts_with("array") || name.starts_with("output") || name == "a" {
        // the array and the log files are the sweep's own
        return Err(bad());
    }
    Ok(format!("#SBATCH {o}"))
}

/// A word quoted for the shell.
fn quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', "'\\''"))
}

/// The array job script of the sweep in `dir` (absolute), running `bin`.
pub fn script(
    dir: &Path,
    spec: &SweepSpec,
    bin: &Path,
    opts: &[String],
) -> Result<String, SweepError> {
    let n = spec.trials.len();
    let name = dir
        .file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "sweep".into());
    let mut s = String::from("#!/bin/bash\n");
    s.push_str(&format!(
        "# swarmlab sweep of {}: {n} trials, one array task each; collect with\n#   swarmlab sweep collect {}\n",
        spec.scenario,
        dir.display()
    ));
    s.push_str(&format!(
        "#SBATCH --job-name=swarmlab-{}\n",
        name.replace(char::is_whitespace, "_")
    ));
    s.push_str(&format!("#SBATCH --array=0-{}\n", n.saturating_sub(1)));
    s.push_str(&format!(
        "#SBATCH --output={}/slurm/%A_%a.out\n",
        dir.display()
    ));
    for o in opts {
        s.push_str(&option_line(o)?);
        s.push('\n');
    }
    s.push_str("set -eu\n");
    s.push_str(&format!(
        "exec {} sweep run-one {} \"$SLURM_ARRAY_TASK_ID\"\n",
        quote(&bin.display().to_string()),
        quote(&dir.display().to_string())
    ));
    Ok(s)
}

/// Writes `DIR/sweep.sbatch` (and the `slurm/` folder for the tasks' logs); returns its path.
pub fn write(dir: &Path, spec: &SweepSpec, opts: &[String]) -> Result<PathBuf, SweepError> {
    let dir = dir.canonicalize().map_err(SweepError::io(dir))?;
    let bin = std::env::current_exe().map_err(SweepError::io("the swarmlab binary"))?;
    let text = script(&dir, spec, &bin, opts)?;
    std::fs::create_dir_all(dir.join("slurm")).map_err(SweepError::io(dir.join("slurm")))?;
    let path = dir.join("sweep.sbatch");
    std::fs::write(&path, text).map_err(SweepError::io(&path))?;
    Ok(path)
}

/// Submits the script with `sbatch --parsable`; returns the array job's id.
pub fn submit(script: &Path) -> Result<String, SweepError> {
    let out = std::process::Command::new("sbatch")
        .arg("--parsable")
        .arg(script)
        .output()
        .map_err(|e| SweepError::Submit(format!("cannot run sbatch (is Slurm installed?): {e}")))?;
    if !out.status.success() {
        return Err(SweepError::Submit(
            String::from_utf8_lossy(&out.stderr).trim().to_string(),
        ));
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let id = text.trim().split(';').next().unwrap_or("").to_string();
    if id.is_empty() {
        return Err(SweepError::Submit("no job id in its answer".into()));
    }
    Ok(id)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sweep::spec::{plan_trials, Axis};

    #[test]
    fn options_become_sbatch_lines() {
        assert_eq!(
            option_line("--time=00:10:00").unwrap(),
            "#SBATCH --time=00:10:00"
        );
        assert_eq!(option_line("mem=1G").unwrap(), "#SBATCH --mem=1G");
        assert_eq!(option_line("-c 2").unwrap(), "#SBATCH -c 2");
        for bad in ["", "--array=0-3", "a\nb", "--output=x"] {
            assert!(option_line(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn script_has_the_array_and_runs_one_trial_per_task() {
        let vary = vec![Axis {
            key: "control.kp".into(),
            values: vec!["1".into(), "2".into(), "3".into()],
        }];
        let spec = SweepSpec {
            scenario: "s.toml".into(),
            trials: plan_trials(&vary, &[1, 2]),
            vary,
            seeds: vec![1, 2],
            set: vec![],
            robots: None,
        };
        let s = script(
            Path::new("/data/my sweep"),
            &spec,
            Path::new("/opt/swarmlab"),
            &["--time=5".into()],
        )
        .unwrap();
        assert!(s.contains("#SBATCH --array=0-5\n"), "{s}");
        assert!(s.contains("#SBATCH --time=5\n"));
        assert!(s.contains("#SBATCH --output=/data/my sweep/slurm/%A_%a.out\n"));
        assert!(s.ends_with(
            "exec '/opt/swarmlab' sweep run-one '/data/my sweep' \"$SLURM_ARRAY_TASK_ID\"\n"
        ));
    }
}
