//! `config check`: every problem of a merged configuration tree, each with its key. A failing
//! key is reset to its default and the tree checked again, so that one bad value does not hide
//! the rest of the file.

use super::{Config, ConfigError};

/// Most problems `config check` reports for one file.
const MAX_PROBLEMS: usize = 64;

/// One step of a dotted path with optional indices: `modes[0]`.
fn steps(path: &str) -> Vec<Result<String, usize>> {
    let mut out = Vec::new();
    for part in path.split('.') {
        let mut it = part.split('[');
        if let Some(name) = it.next() {
            if !name.is_empty() {
                out.push(Ok(name.to_string()));
            }
        }
        for idx in it {
            match idx.trim_end_matches(']').parse::<usize>() {
                Ok(i) => out.push(Err(i)),
                Err(_) => out.push(Ok(idx.to_string())),
            }
        }
    }
    out
}

fn get<'a>(v: &'a toml::Value, path: &[Result<String, usize>]) -> Option<&'a toml::Value> {
    path.iter().try_fold(v, |v, s| match s {
        Ok(k) => v.get(k.as_str()),
        Err(i) => v.get(*i),
    })
}

/// Replaces the value at `path` by the defaults' (or removes it); false if nothing changed.
fn repair(tree: &mut toml::Value, defaults: &toml::Value, path: &str) -> bool {
    let steps = steps(path);
    let Some((last, parent)) = steps.split_last() else {
        return false;
    };
    let replacement = get(defaults, &steps).cloned();
    let mut node = tree;
    for s in parent {
        let next = match s {
            Ok(k) => node.get_mut(k.as_str()),
            Err(i) => node.get_mut(*i),
        };
        match next {
            Some(n) => node = n,
            None => return false,
        }
    }
    match (last, node) {
        (Ok(k), toml::Value::Table(t)) => match replacement {
            Some(r) if t.get(k.as_str()) != Some(&r) => {
                t.insert(k.clone(), r);
                true
            }
            Some(_) => false,
            None => t.remove(k.as_str()).is_some(),
        },
        (Err(i), toml::Value::Array(a)) if *i < a.len() => match replacement {
            Some(r) if a[*i] != r => {
                a[*i] = r;
                true
            }
            _ => false,
        },
        _ => false,
    }
}

fn key_of(e: &ConfigError) -> Option<&str> {
    match e {
        ConfigError::Invalid { key, .. } => Some(key),
        _ => None,
    }
}

/// Every problem of a merged configuration tree (empty if it is valid): each failing key is
/// reported, then reset to its default so that the rest of the file is checked too.
pub fn check_tree(mut tree: toml::Value, defaults: &toml::Value) -> Vec<ConfigError> {
    let mut problems: Vec<ConfigError> = Vec::new();
    while problems.len() < MAX_PROBLEMS {
        let cfg: Config = match serde_path_to_error::deserialize(tree.clone()) {
            Ok(c) => c,
            Err(e) => {
                let err = super::de_error(e);
                let fixed = key_of(&err).is_some_and(|k| repair(&mut tree, defaults, k));
                problems.push(err);
                if fixed {
                    continue;
                }
                break;
            }
        };
        let found = cfg.problems();
        if found.is_empty() {
            break;
        }
        let mut fixed = false;
        for err in found {
            if problems.iter().any(|p| p.to_string() == err.to_string()) {
                continue;
            }
            fixed |= key_of(&err).is_some_and(|k| repair(&mut tree, defaults, k));
            problems.push(err);
        }
        if !fixed {
            break;
        }
    }
    problems
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;

    pub(crate) fn tree(text: &str) -> toml::Value {
        let mut t = super::super::parse("config/default.toml", super::super::DEFAULT_TOML).unwrap();
        super::super::merge(&mut t, super::super::parse("test.toml", text).unwrap());
        t
    }

    pub(crate) fn problems(text: &str) -> Vec<String> {
        match Config::check_tree("test.toml", tree(text)) {
            Ok(_) => Vec::new(),
            Err(ConfigError::Problems { problems, .. }) => {
                problems.iter().map(ToString::to_string).collect()
            }
            Err(e) => vec![e.to_string()],
        }
    }

    #[test]
    fn check_reports_every_problem_with_its_key() {
        let p = problems(
            "[control]\nkp = -1\nkpp = 2\n[grid]\nmesh = 4\n[sim]\ndt = 0\n[station]\nlisten = \"nope\"\n[camera]\nalpha = 2\n[link]\nmax_connections = 0\n",
        );
        for key in [
            "control.kpp:",
            "control.kp:",
            "grid.mesh:",
            "sim.dt:",
            "station.listen:",
            "link.max_connections:",
        ] {
            assert!(
                p.iter().any(|l| l.starts_with(key)),
                "{key} missing in {p:#?}"
            );
        }
        assert!(problems("").is_empty());
        let p = problems("[station.realtime]\nlead_us = 6000\nwarm_us = 30000\n");
        for key in ["station.realtime.lead_us:", "station.realtime.warm_us:"] {
            assert!(p.iter().any(|l| l.starts_with(key)), "{key} in {p:#?}");
        }
        // type errors and unknown fields in several sections
        let p = problems("[grid]\ndim = \"two\"\n[kernel]\nkind = \"sticky\"\n[nosuch]\nx = 1\n");
        assert_eq!(p.len(), 3, "{p:#?}");
    }
}
