//! Recordings from Python: each table read by the library's recording reader into typed
//! columns, handed to NumPy without a copy (whole numbers as int64, floats as float64 with NaN
//! for an empty field, text as category codes and their categories), and the event logs.

use std::collections::HashMap;
use std::path::PathBuf;

use numpy::IntoPyArray;
use pyo3::prelude::*;
use pyo3::types::{PyList, PyTuple};

use swarmlab::recording::{read_jsonl, read_table as read, Column};

use crate::errors::recording_error;

/// Text as (codes, categories): codes index the categories in their order of appearance.
fn categories(values: Vec<String>) -> (Vec<i32>, Vec<String>) {
    let mut index: HashMap<String, i32> = HashMap::new();
    let mut cats = Vec::new();
    let codes = values
        .into_iter()
        .map(|v| {
            *index.entry(v).or_insert_with_key(|k| {
                cats.push(k.clone());
                cats.len() as i32 - 1
            })
        })
        .collect();
    (codes, cats)
}

/// Table `name` of the recording in `dir` as `([(column, values)], torn)`, None when the
/// recording has no such table. `values` is an ndarray, or `(codes, categories)` for text.
#[pyfunction]
pub fn read_table<'py>(
    py: Python<'py>,
    dir: PathBuf,
    name: String,
) -> PyResult<Option<Bound<'py, PyTuple>>> {
    let Some(table) = py.detach(|| read(&dir, &name)).map_err(recording_error)? else {
        return Ok(None);
    };
    let columns = PyList::empty(py);
    for (col, values) in table.columns {
        let v: Bound<'py, PyAny> = match values {
            Column::Whole(v) => v.into_pyarray(py).into_any(),
            Column::Float(v) => v.into_pyarray(py).into_any(),
            Column::Text(v) => {
                let (codes, cats) = py.detach(|| categories(v));
                PyTuple::new(
                    py,
                    [
                        codes.into_pyarray(py).into_any(),
                        cats.into_pyobject(py)?.into_any(),
                    ],
                )?
                .into_any()
            }
        };
        columns.append((col, v))?;
    }
    Ok(Some(PyTuple::new(
        py,
        [
            columns.into_any(),
            table.torn.into_pyobject(py)?.to_owned().into_any(),
        ],
    )?))
}

/// A JSON-lines file (`events.jsonl`, `links.jsonl`) as `(json_array_text, torn)`.
#[pyfunction]
pub fn read_events(py: Python<'_>, path: PathBuf) -> PyResult<(String, bool)> {
    let (values, torn) = py.detach(|| read_jsonl(&path)).map_err(recording_error)?;
    Ok((serde_json::Value::Array(values).to_string(), torn))
}

/// What `swarmlab trial check DIR` prints for the recording in `dir`, as JSON text.
#[pyfunction]
pub fn check_recording(py: Python<'_>, dir: PathBuf) -> PyResult<String> {
    let c = py
        .detach(|| swarmlab::recording::check(&dir))
        .map_err(recording_error)?;
    serde_json::to_string(&c).map_err(recording_error)
}
