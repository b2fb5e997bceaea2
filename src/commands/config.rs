//! `swarmlab config check FILE`: validate a configuration file, every problem with its key.

use std::path::Path;

use swarmlab::config::Config;

/// Checks `file`; every problem is reported (exit 2 on any).
pub fn check(file: &Path) -> anyhow::Result<()> {
    Config::check_file(file)?;
    println!("{}: ok", file.display());
    Ok(())
}
