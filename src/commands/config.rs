//! `swarmlab config check FILE`: validate a configuration file, every problem with its key, and
//! print the stability guard's estimate of a passing one.

use std::path::Path;

use swarmlab::config::Config;

/// Checks `file`; every problem is reported (exit 2 on any).
pub fn check(file: &Path) -> anyhow::Result<()> {
    let cfg = Config::check_file(file)?;
    let e = cfg.step_estimate();
    println!(
        "{}: ok (stability guard: a tick moves an agent by up to {:.3} of {:.3}; Kp dt = {:.2})",
        file.display(),
        e.step(),
        e.limit,
        e.kp_dt
    );
    Ok(())
}
