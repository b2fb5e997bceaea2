//! Python values to JSON (for the library's serde parsers): dicts, lists, tuples, numbers,
//! strings, booleans, None, and NumPy arrays and scalars (through their `tolist()`).

use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyList, PyString, PyTuple};

use crate::errors::ConfigError;

/// `obj` as a JSON value; a value JSON cannot hold is a [`ConfigError`] naming its key.
pub fn to_json(obj: &Bound<'_, PyAny>) -> PyResult<serde_json::Value> {
    value(obj, "")
}

/// `obj` (at `path` in the document, for errors) as a JSON value.
fn value(obj: &Bound<'_, PyAny>, path: &str) -> PyResult<serde_json::Value> {
    use serde_json::Value;
    if obj.is_none() {
        return Ok(Value::Null);
    }
    if let Ok(b) = obj.cast::<PyBool>() {
        return Ok(Value::Bool(b.is_true()));
    }
    if obj.is_instance_of::<PyInt>() {
        if let Ok(i) = obj.extract::<i64>() {
            return Ok(Value::from(i));
        }
        return Ok(Value::from(obj.extract::<u64>()?));
    }
    if obj.is_instance_of::<PyFloat>() {
        let x: f64 = obj.extract()?;
        return serde_json::Number::from_f64(x)
            .map(Value::Number)
            .ok_or_else(|| ConfigError::new_err(format!("{}: must be finite, got {x}", at(path))));
    }
    if let Ok(s) = obj.cast::<PyString>() {
        return Ok(Value::String(s.to_cow()?.into_owned()));
    }
    if let Ok(d) = obj.cast::<PyDict>() {
        let mut map = serde_json::Map::new();
        for (k, v) in d.iter() {
            let key: String = k.extract().map_err(|_| {
                ConfigError::new_err(format!("{}: keys must be strings, got {k}", at(path)))
            })?;
            let inner = if path.is_empty() {
                key.clone()
            } else {
                format!("{path}.{key}")
            };
            map.insert(key, value(&v, &inner)?);
        }
        return Ok(Value::Object(map));
    }
    if obj.is_instance_of::<PyList>() || obj.is_instance_of::<PyTuple>() {
        let items = obj
            .try_iter()?
            .enumerate()
            .map(|(i, item)| value(&item?, &format!("{path}[{i}]")))
            .collect::<PyResult<Vec<_>>>()?;
        return Ok(Value::Array(items));
    }
    if obj.hasattr("tolist")? {
        // NumPy arrays and scalars
        return value(&obj.call_method0("tolist")?, path);
    }
    Err(ConfigError::new_err(format!(
        "{}: a value of type {} is not a number, string, list or dict",
        at(path),
        obj.get_type().name()?
    )))
}

fn at(path: &str) -> &str {
    if path.is_empty() {
        "value"
    } else {
        path
    }
}
