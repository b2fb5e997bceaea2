//! The Prometheus text exposition format (version 0.0.4): a writer for counters, gauges and
//! histograms with `# HELP` / `# TYPE` lines, and a strict parser of the same format (for
//! tests and the load tools).

use std::collections::BTreeMap;
use std::fmt::Write;

/// The `Content-Type` of the text format.
pub const CONTENT_TYPE: &str = "text/plain; version=0.0.4; charset=utf-8";

/// Escapes a label value (backslash, double quote, newline).
fn escape(v: &str) -> String {
    v.replace('\\', "\\\\")
        .replace('"', "\\\"")
        .replace('\n', "\\n")
}

fn labels(l: &[(&str, &str)]) -> String {
    if l.is_empty() {
        return String::new();
    }
    let inner: Vec<String> = l
        .iter()
        .map(|(k, v)| format!("{k}=\"{}\"", escape(v)))
        .collect();
    format!("{{{}}}", inner.join(","))
}

fn number(v: f64) -> String {
    if v.is_nan() {
        "NaN".into()
    } else if v == f64::INFINITY {
        "+Inf".into()
    } else if v == f64::NEG_INFINITY {
        "-Inf".into()
    } else {
        format!("{v}")
    }
}

/// Builds one exposition document.
#[derive(Debug, Default)]
pub struct Exposition {
    out: String,
}

impl Exposition {
    pub fn new() -> Self {
        Self::default()
    }

    fn header(&mut self, name: &str, kind: &str, help: &str) {
        let _ = writeln!(self.out, "# HELP {name} {}", help.replace('\n', " "));
        let _ = writeln!(self.out, "# TYPE {name} {kind}");
    }

    /// A monotonic counter; `name` should end in `_total`.
    pub fn counter(&mut self, name: &str, help: &str, value: u64) {
        self.header(name, "counter", help);
        let _ = writeln!(self.out, "{name} {value}");
    }

    /// A counter with one sample per label set.
    pub fn counter_family(&mut self, name: &str, help: &str, samples: &[(Vec<(&str, &str)>, u64)]) {
        self.header(name, "counter", help);
        for (l, v) in samples {
            let _ = writeln!(self.out, "{name}{} {v}", labels(l));
        }
    }

    /// A gauge.
    pub fn gauge(&mut self, name: &str, help: &str, value: f64) {
        self.gauge_family(name, help, &[(Vec::new(), value)]);
    }

    /// A gauge with one sample per label set (none is fine: the family is still declared).
    pub fn gauge_family(&mut self, name: &str, help: &str, samples: &[(Vec<(&str, &str)>, f64)]) {
        self.header(name, "gauge", help);
        for (l, v) in samples {
            let _ = writeln!(self.out, "{name}{} {}", labels(l), number(*v));
        }
    }

    /// A histogram from upper bounds and the (non-cumulative) count in each bucket, the last
    /// one being the `+Inf` overflow; `sum` in the bounds' unit.
    pub fn histogram(&mut self, name: &str, help: &str, bounds: &[f64], counts: &[u64], sum: f64) {
        self.header(name, "histogram", help);
        let mut acc = 0u64;
        for (i, c) in counts.iter().enumerate() {
            acc += c;
            let le = bounds.get(i).map_or("+Inf".to_string(), |b| number(*b));
            let _ = writeln!(self.out, "{name}_bucket{{le=\"{le}\"}} {acc}");
        }
        let _ = writeln!(self.out, "{name}_sum {}", number(sum));
        let _ = writeln!(self.out, "{name}_count {acc}");
    }

    /// The document.
    pub fn finish(self) -> String {
        self.out
    }
}

/// A parse error of an exposition document, with its line number.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("line {line}: {reason}")]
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_what_it_parses() {
        let mut e = Exposition::new();
        e.counter("a_total", "things", 3);
        e.gauge_family(
            "rtt_seconds",
            "round trip",
            &[
                (vec![("robot", "1")], 0.002),
                (vec![("robot", "q\"x")], f64::NAN),
            ],
        );
        e.gauge_family("empty", "no samples yet", &[]);
        e.histogram("lat_seconds", "latency", &[0.001, 0.01], &[2, 1, 1], 0.5);
        let text = e.finish();
        let m = parse(&text).unwrap();
        assert_eq!(m["a_total"], 3.0);
        assert_eq!(m["rtt_seconds{robot=\"1\"}"], 0.002);
        assert_eq!(m["lat_seconds_bucket{le=\"0.001\"}"], 2.0);
        assert_eq!(m["lat_seconds_bucket{le=\"0.01\"}"], 3.0);
        assert_eq!(m["lat_seconds_bucket{le=\"+Inf\"}"], 4.0);
        assert_eq!(m["lat_seconds_count"], 4.0);
        assert_eq!(m["lat_seconds_sum"], 0.5);
        assert!(text.contains("# TYPE empty gauge"));
    }

    #[test]
    fn rejects_malformed_documents() {
        for bad in [
            "x 1\n",                           // no TYPE
            "# TYPE x counter\nx\n",           // no value
            "# TYPE x counter\nx one\n",       // bad value
            "# TYPE x counter\nx{a=b} 1\n",    // unquoted label
            "# TYPE x counter\nx{a=\"b\" 1\n", // unclosed
            "# TYPE 1x counter\n",             // bad name
            "# TYPE x counter\n# TYPE x counter\n",
            "# TYPE x counter\nx 1\nx 2\n",
            "# WHAT x\n",
        ] {
            assert!(parse(bad).is_err(), "{bad:?}");
        }
    }
}
