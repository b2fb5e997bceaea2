//! A strict reader of the Prometheus text exposition format, for tests that scrape
//! `/metrics`: every sample line is `name{labels} value`, every family declared by `# TYPE`.

use std::collections::BTreeMap;

/// A parse error of an exposition document, with its line number.
#[derive(Debug, Clone, PartialEq)]
pub struct ParseError {
    pub line: usize,
    pub reason: String,
}

fn valid_name(n: &str) -> bool {
    let mut c = n.chars();
    matches!(c.next(), Some(ch) if ch.is_ascii_alphabetic() || ch == '_' || ch == ':')
        && c.all(|ch| ch.is_ascii_alphanumeric() || ch == '_' || ch == ':')
}

fn parse_value(v: &str) -> Option<f64> {
    match v {
        "+Inf" => Some(f64::INFINITY),
        "-Inf" => Some(f64::NEG_INFINITY),
        "NaN" => Some(f64::NAN),
        _ => v.parse().ok(),
    }
}

/// Parses a document strictly: every sample line is `name{labels} value`, every family is
/// declared by a `# TYPE` line before its samples. Returns each sample by its series key
/// (`name` or `name{k="v",...}` exactly as written).
pub fn parse(text: &str) -> Result<BTreeMap<String, f64>, ParseError> {
    let mut types: BTreeMap<String, String> = BTreeMap::new();
    let mut out = BTreeMap::new();
    for (i, line) in text.lines().enumerate() {
        let err = |reason: String| ParseError {
            line: i + 1,
            reason,
        };
        if line.is_empty() {
            continue;
        }
        if let Some(rest) = line.strip_prefix("# ") {
            let mut parts = rest.splitn(3, ' ');
            match (parts.next(), parts.next(), parts.next()) {
                (Some("TYPE"), Some(name), Some(kind)) => {
                    if !valid_name(name) {
                        return Err(err(format!("bad metric name {name:?}")));
                    }
                    if !["counter", "gauge", "histogram", "summary", "untyped"].contains(&kind) {
                        return Err(err(format!("bad type {kind:?}")));
                    }
                    if types.insert(name.to_string(), kind.to_string()).is_some() {
                        return Err(err(format!("{name} declared twice")));
                    }
                }
                (Some("HELP"), Some(name), _) if valid_name(name) => {}
                _ => return Err(err(format!("bad comment {line:?}"))),
            }
            continue;
        }
        let (series, value) = line
            .rsplit_once(' ')
            .ok_or_else(|| err(format!("no value in {line:?}")))?;
        let value = parse_value(value).ok_or_else(|| err(format!("bad value in {line:?}")))?;
        let name = match series.split_once('{') {
            Some((n, rest)) => {
                let body = rest
                    .strip_suffix('}')
                    .ok_or_else(|| err(format!("unclosed labels in {line:?}")))?;
                for pair in body.split(',').filter(|p| !p.is_empty()) {
                    let (k, v) = pair
                        .split_once('=')
                        .ok_or_else(|| err(format!("bad label {pair:?}")))?;
                    let quoted = v.len() >= 2 && v.starts_with('"') && v.ends_with('"');
                    if !(valid_name(k) && quoted) {
                        return Err(err(format!("bad label {pair:?}")));
                    }
                }
                n
            }
            None => series,
        };
        if !valid_name(name) {
            return Err(err(format!("bad metric name {name:?}")));
        }
        let family = ["_bucket", "_sum", "_count"]
            .iter()
            .find_map(|s| {
                name.strip_suffix(s)
                    .filter(|f| types.get(*f).is_some_and(|t| t == "histogram"))
            })
            .unwrap_or(name);
        if !types.contains_key(family) {
            return Err(err(format!("{name} has no # TYPE line before it")));
        }
        if out.insert(series.to_string(), value).is_some() {
            return Err(err(format!("{series} given twice")));
        }
    }
    Ok(out)
}
