//! `swarmlab control --snapshot FILE`: evaluate the controller once on logged positions and
//! print the result as JSON.

use std::path::Path;

use swarmlab::config::ConfigError;

/// Reads, evaluates and prints one snapshot.
pub fn run(snapshot: &Path) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(snapshot).map_err(|e| ConfigError::Io {
        path: snapshot.display().to_string(),
        reason: e.to_string(),
    })?;
    let input = swarmlab::snapshot::parse(&text)?;
    let out = swarmlab::snapshot::evaluate(&input);
    println!("{}", serde_json::to_string(&out)?);
    Ok(())
}
