//! Dotted `key=value` overrides applied to the configuration tree before it is checked.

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
}
