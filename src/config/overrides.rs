//! Overrides applied to the configuration tree before it is checked: dotted `--set key=value`
//! arguments and `SWARMLAB__SECTION__KEY` environment variables.

use super::ConfigError;

/// Applies `key.path=value` to `tree`; the value is read as a TOML value (a bare word that is
/// not valid TOML is taken as a string, so `control.law=paper` works).
pub fn apply_override(tree: &mut toml::Value, arg: &str) -> Result<(), ConfigError> {
    let bad = |reason: &str| ConfigError::Override {
        arg: arg.to_string(),
        reason: reason.to_string(),
    };
    let (key, raw) = arg
        .split_once('=')
        .ok_or_else(|| bad("expected key=value"))?;
    let key = key.trim();
    if key.is_empty() || key.split('.').any(|p| p.is_empty()) {
        return Err(bad("the key must be a dotted path like control.kp"));
    }
    let raw = raw.trim();
    let value = match format!("v = {raw}").parse::<toml::Table>() {
        Ok(mut t) => t
            .remove("v")
            .unwrap_or(toml::Value::String(raw.to_string())),
        Err(_) => toml::Value::String(raw.to_string()),
    };
    let mut node = tree;
    let parts: Vec<&str> = key.split('.').collect();
    for (i, part) in parts.iter().enumerate() {
        let table = node
            .as_table_mut()
            .ok_or_else(|| bad(&format!("{} is not a table", parts[..i].join("."))))?;
        if i + 1 == parts.len() {
            table.insert(part.to_string(), value);
            return Ok(());
        }
        node = table
            .entry(part.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
    }
    Ok(())
}

/// Prefix of environment overrides: `SWARMLAB__CONTROL__KP=10` sets `control.kp`.
pub const ENV_PREFIX: &str = "SWARMLAB__";

/// The `--set` form of every `SWARMLAB__A__B=value` variable in `vars`, as (variable, override).
pub fn env_overrides<I>(vars: I) -> Vec<(String, String)>
where
    I: IntoIterator<Item = (String, String)>,
{
    let mut out: Vec<(String, String)> = vars
        .into_iter()
        .filter_map(|(k, v)| {
            let rest = k.strip_prefix(ENV_PREFIX)?;
            let key = rest
                .split("__")
                .map(str::to_ascii_lowercase)
                .collect::<Vec<_>>()
                .join(".");
            Some((k, format!("{key}={v}")))
        })
        .collect();
    out.sort();
    out
}

/// Applies environment overrides to a tree; errors name the variable, never its value.
pub(crate) fn apply_env(
    tree: &mut toml::Value,
    vars: &[(String, String)],
) -> Result<(), ConfigError> {
    for (var, set) in vars {
        apply_override(tree, set).map_err(|e| ConfigError::Env {
            var: var.clone(),
            reason: match e {
                ConfigError::Override { reason, .. } => reason,
                other => other.to_string(),
            },
        })?;
    }
    Ok(())
}

/// The process environment's overrides.
pub(crate) fn process_env() -> Vec<(String, String)> {
    env_overrides(
        std::env::vars_os()
            .filter_map(|(k, v)| Some((k.into_string().ok()?, v.into_string().ok()?))),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sets_nested_values_with_toml_types() {
        let mut t: toml::Value = toml::Value::Table("[a]\nb = 1".parse().unwrap());
        apply_override(&mut t, "a.b=2.5").unwrap();
        apply_override(&mut t, "a.c=word").unwrap();
        apply_override(&mut t, "x.y=[1, 2]").unwrap();
        assert_eq!(t["a"]["b"].as_float(), Some(2.5));
        assert_eq!(t["a"]["c"].as_str(), Some("word"));
        assert_eq!(t["x"]["y"].as_array().map(|a| a.len()), Some(2));
    }

    #[test]
    fn rejects_malformed_arguments() {
        let mut t = toml::Value::Table(toml::Table::new());
        assert!(apply_override(&mut t, "novalue").is_err());
        assert!(apply_override(&mut t, ".kp=1").is_err());
        apply_override(&mut t, "a=1").unwrap();
        assert!(apply_override(&mut t, "a.b=1").is_err());
    }

    #[test]
    fn env_variables_become_dotted_overrides() {
        let vars = [
            ("SWARMLAB__CONTROL__KP", "10"),
            ("SWARMLAB__STATION__DATA_ROOT", "/data"),
            ("SWARMLAB_API_TOKEN", "ignored"),
            ("PATH", "/bin"),
        ]
        .map(|(k, v)| (k.to_string(), v.to_string()));
        let o = env_overrides(vars);
        assert_eq!(
            o.iter().map(|(_, s)| s.as_str()).collect::<Vec<_>>(),
            ["control.kp=10", "station.data_root=/data"]
        );
        let mut t = super::super::check::tests::tree("");
        apply_env(&mut t, &o).unwrap();
        let c = super::super::Config::from_tree(t).unwrap();
        assert_eq!(c.control.kp, 10.0);
        assert_eq!(c.station.data_root, "/data");
    }

    #[test]
    fn env_errors_name_the_variable_not_the_value() {
        let o = env_overrides([("SWARMLAB__".to_string(), "s3cret".to_string())]);
        let e = apply_env(&mut super::super::check::tests::tree(""), &o)
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("environment SWARMLAB__:"), "{e}");
        assert!(!e.contains("s3cret"), "{e}");
    }
}
