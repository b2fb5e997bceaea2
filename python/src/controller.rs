//! `swarmlab.Controller`: the controller of a snapshot (the keys of `swarmlab control
//! --snapshot`'s JSON, parsed and validated by the library's own snapshot parser), planned once
//! and evaluated on NumPy arrays of positions with the GIL released.

use numpy::ndarray::{Array, Array2, IxDyn};
use numpy::{
    AllowTypeChange, IntoPyArray, PyArray2, PyArrayLike2, PyArrayMethods, PyReadonlyArray2,
    PyReadonlyArrayDyn, PyUntypedArrayMethods,
};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use swarmlab::snapshot::{self, SnapshotController, SnapshotInput};

use crate::convert::to_json;
use crate::errors::{config_error, ConfigError};

/// The controller of one snapshot, evaluated on positions of any swarm size.
///
/// ``Controller(**snapshot)`` takes the keys of the snapshot JSON that ``swarmlab control
/// --snapshot FILE`` reads: ``dim`` (1..=3), ``mesh`` (nodes per axis, 8..=1024), ``kp``
/// (proportional gain, 1/time), ``law`` (``"tracking"`` or ``"paper"``), ``bandwidth`` (KDE
/// sigma, domain units), ``kernel`` (dict: ``kind``, ``length``, ``strength``, ``images``, ...),
/// ``desired`` (dict with ``modes``: ``mean``, ``kappa``, ``weight``), and every other control key
/// the snapshot accepts; ``positions`` is optional here (the positions ``velocities()`` uses when
/// called without any). Units are the controller's: the domain is [-pi, pi)^dim, time is
/// nondimensional, velocities are domain units per unit time. ``threads`` (keyword): how many threads
/// an evaluation uses; 1 evaluates on the calling thread alone, more on a pool of the
/// controller's own (default: the global pool, one thread per core).
///
/// A bad key or value raises ``swarmlab.ConfigError`` naming the key.
#[pyclass(module = "swarmlab._swarmlab", name = "Controller")]
pub struct Controller {
    input: SnapshotInput,
    /// Planned for the swarm size of the last evaluation.
    planned: Option<SnapshotController>,
    threads: Threads,
    has_positions: bool,
}

/// Where a controller plans and evaluates.
enum Threads {
    /// On the caller's thread, splitting work across rayon's global pool (one thread per core).
    Global,
    /// On the caller's thread alone: no pool and no hand-off per call.
    Serial,
    /// On a pool of its own of more than one thread.
    Pool(rayon::ThreadPool),
}

impl Threads {
    /// Runs `f` where this controller plans and evaluates.
    fn run<R: Send>(&self, f: impl FnOnce() -> R + Send) -> R {
        match self {
            Threads::Global => f(),
            Threads::Serial => swarmlab::continuum::threads::serial(f),
            Threads::Pool(p) => p.install(f),
        }
    }
}

impl std::fmt::Debug for Controller {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Controller")
            .field("dim", &self.input.dim)
            .field("mesh", &self.input.mesh)
            .finish()
    }
}

/// The positions of an evaluation, flat: borrowed from a C-contiguous array, else copied.
fn flat_positions(
    dim: usize,
    arr: &PyReadonlyArray2<'_, f64>,
) -> PyResult<(usize, Vec<f64>, bool)> {
    let shape = arr.shape();
    if shape[1] != dim || shape[0] == 0 {
        return Err(ConfigError::new_err(format!(
            "positions: needs an (N, {dim}) array with N >= 1, got shape ({}, {})",
            shape[0], shape[1]
        )));
    }
    let view = arr.as_array();
    if let Some(i) = view
        .rows()
        .into_iter()
        .position(|r| r.iter().any(|x| !x.is_finite()))
    {
        return Err(ConfigError::new_err(format!(
            "positions[{i}]: must be finite numbers"
        )));
    }
    // `as_slice` also accepts a Fortran-ordered array, whose memory is not row by row
    if arr.is_c_contiguous() && arr.as_slice().is_ok() {
        Ok((shape[0], Vec::new(), true))
    } else {
        Ok((shape[0], view.iter().copied().collect(), false))
    }
}

/// The controller of `input` planned for `n` agents (planned again when the size changes).
fn planned_for<'a>(
    planned: &'a mut Option<SnapshotController>,
    input: &SnapshotInput,
    n: usize,
) -> &'a mut SnapshotController {
    if planned.as_ref().map(|c| c.agents()) != Some(n) {
        *planned = None;
    }
    planned.get_or_insert_with(|| SnapshotController::new(input, n))
}

impl Controller {
    /// [`Self::velocities`] on an array.
    fn velocities_of<'py>(
        &mut self,
        py: Python<'py>,
        positions: &PyReadonlyArray2<'py, f64>,
        out: Option<Bound<'py, PyArray2<f64>>>,
        desired: Option<(&[f64], &[f64])>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let d = self.input.dim;
        let (n, copied, borrowed) = flat_positions(d, positions)?;
        let out = match out {
            Some(o) if o.shape() != [n, d] => {
                return Err(ConfigError::new_err(format!(
                    "out: needs shape ({n}, {d}), got {:?}",
                    o.shape()
                )))
            }
            Some(o) if !o.is_c_contiguous() => {
                return Err(ConfigError::new_err("out: needs a C-contiguous array"))
            }
            Some(o) => o,
            None => PyArray2::<f64>::zeros(py, [n, d], false),
        };
        {
            let mut w = out
                .try_readwrite()
                .map_err(|e| ConfigError::new_err(format!("out: {e}")))?;
            let u = w
                .as_slice_mut()
                .map_err(|e| ConfigError::new_err(format!("out: {e}")))?;
            let flat: &[f64] = if borrowed {
                positions.as_slice().unwrap_or(&[])
            } else {
                &copied
            };
            let (planned, input) = (&mut self.planned, &self.input);
            py.detach(|| {
                self.threads.run(|| {
                    // planned where it runs: the plans are sized for those threads
                    let c = planned_for(planned, input, n);
                    match desired {
                        Some((rd, rdt)) => c.evaluate_desired(flat, rd, rdt, u),
                        None => c.evaluate(flat, u),
                    }
                })
            });
        }
        Ok(out.into_any())
    }

    /// [`Self::interaction`] on an array.
    fn interaction_of<'py>(
        &mut self,
        py: Python<'py>,
        positions: &PyReadonlyArray2<'py, f64>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let d = self.input.dim;
        let (n, copied, borrowed) = flat_positions(d, positions)?;
        let flat: &[f64] = if borrowed {
            positions.as_slice().unwrap_or(&[])
        } else {
            &copied
        };
        let mut v = vec![0.0; n * d];
        let (planned, input) = (&mut self.planned, &self.input);
        py.detach(|| {
            self.threads
                .run(|| planned_for(planned, input, n).interaction(flat, &mut v))
        });
        let a = Array2::from_shape_vec((n, d), v)
            .map_err(|e| pyo3::exceptions::PyRuntimeError::new_err(e.to_string()))?;
        Ok(a.into_pyarray(py).into_any())
    }

    /// The snapshot's own positions as an array, for calls without positions.
    fn own_positions<'py>(
        &self,
        py: Python<'py>,
        positions: Option<PyArrayLike2<'py, f64, AllowTypeChange>>,
    ) -> PyResult<PyArrayLike2<'py, f64, AllowTypeChange>> {
        match positions {
            Some(p) => Ok(p),
            None if self.has_positions => {
                let flat: Vec<f64> = self.input.positions.iter().flatten().copied().collect();
                let arr =
                    Array2::from_shape_vec((self.input.positions.len(), self.input.dim), flat)
                        .map_err(|e| ConfigError::new_err(format!("positions: {e}")))?
                        .into_pyarray(py);
                arr.into_any().extract()
            }
            None => Err(ConfigError::new_err(
                "positions: none given, and the snapshot has none",
            )),
        }
    }

    /// A grid field of the last evaluation as an array of shape (mesh,) * dim.
    fn field<'py>(
        &self,
        py: Python<'py>,
        f: impl Fn(&SnapshotController) -> Vec<f64>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let Some(c) = &self.planned else {
            return Err(pyo3::exceptions::PyRuntimeError::new_err(
                "no evaluation yet: call velocities() first",
            ));
        };
        let shape = vec![self.input.mesh; self.input.dim];
        let a = Array::from_shape_vec(IxDyn(&shape), f(c))
            .map_err(|e| pyo3::exceptions::PyRuntimeError::new_err(e.to_string()))?;
        Ok(a.into_pyarray(py).into_any())
    }
}

#[pymethods]
impl Controller {
    /// Controller.for_trial(scenario=None, set=None) -> Controller
    ///
    /// The built-in law of a headless trial of ``scenario`` (a TOML file; None: the defaults)
    /// with ``set`` overrides (as ``run_trial`` takes them): its grid, bandwidth, kernel and
    /// every control key. Called on a controller's ``TickState`` it returns the inputs the
    /// built-in law computes at that tick, so ``run_trial(scenario,
    /// controller=Controller.for_trial(scenario))`` reproduces the built-in trial's recording
    /// bit for bit: the reference to compare a law of one's own against.
    #[staticmethod]
    #[pyo3(signature = (scenario = None, set = None))]
    fn for_trial(
        py: Python<'_>,
        scenario: Option<std::path::PathBuf>,
        set: Option<Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let set: Vec<String> = py
            .import("swarmlab.trials")?
            .call_method1("overrides", (set,))?
            .extract()?;
        let cfg =
            swarmlab::config::Config::load(scenario.as_deref(), &set).map_err(config_error)?;
        let mut doc = snapshot::document_of(&cfg);
        doc["positions"] = serde_json::json!([vec![0.0; cfg.grid.dim]]);
        let input = snapshot::parse(&doc.to_string()).map_err(config_error)?;
        Ok(Self {
            input,
            planned: None,
            threads: Threads::Global,
            has_positions: false,
        })
    }

    /// controller(state) -> ndarray
    ///
    /// The built-in law as a controller: ``velocities(state.positions, rho_d=state.rho_d,
    /// rho_d_dot=state.rho_d_dot)`` for a ``swarmlab.TickState`` (a state without the grids
    /// uses the snapshot's desired density).
    fn __call__<'py>(
        &mut self,
        py: Python<'py>,
        state: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let positions = state.getattr("positions")?.extract()?;
        let grid = |name: &str| -> PyResult<Option<PyReadonlyArrayDyn<'py, f64>>> {
            let v = state.getattr(name)?;
            if v.is_none() {
                Ok(None)
            } else {
                Ok(Some(v.extract()?))
            }
        };
        let (rd, rdt) = (grid("rho_d")?, grid("rho_d_dot")?);
        self.velocities(py, Some(positions), None, rd, rdt)
    }

    #[new]
    #[pyo3(signature = (*, threads = None, **snapshot))]
    fn new(threads: Option<usize>, snapshot: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
        let mut doc = match snapshot {
            Some(d) => to_json(d.as_any())?,
            None => serde_json::Value::Object(Default::default()),
        };
        let obj = doc
            .as_object_mut()
            .ok_or_else(|| ConfigError::new_err("snapshot: expected keyword arguments"))?;
        let has_positions = obj.contains_key("positions");
        if !has_positions {
            // validated with one agent at the origin; never evaluated
            let dim = obj
                .get("dim")
                .and_then(|d| d.as_u64())
                .unwrap_or(1)
                .clamp(1, 3);
            obj.insert(
                "positions".into(),
                serde_json::json!([vec![0.0; dim as usize]]),
            );
        }
        let input = snapshot::parse(&doc.to_string()).map_err(config_error)?;
        let threads = match threads {
            Some(0) => return Err(ConfigError::new_err("threads: must be at least 1")),
            Some(1) => Threads::Serial,
            Some(t) => Threads::Pool(
                rayon::ThreadPoolBuilder::new()
                    .num_threads(t)
                    .build()
                    .map_err(|e| ConfigError::new_err(format!("threads: {e}")))?,
            ),
            None => Threads::Global,
        };
        Ok(Self {
            input,
            planned: None,
            threads,
            has_positions,
        })
    }

    /// velocities(positions=None, out=None) -> ndarray
    ///
    /// The control velocities u_i at ``positions`` (an (N, dim) array-like of domain
    /// coordinates; any real values, wrapped into [-pi, pi)), as an (N, dim) float64 array in
    /// domain units per unit time. Estimates the density, computes the field and samples it,
    /// with the GIL released. ``out``: a C-contiguous (N, dim) float64 array to write into
    /// (returned). Without ``positions``, the snapshot's own. A new N plans the controller
    /// again (the desired density is normalised to N agents).
    ///
    /// ``rho_d`` and ``rho_d_dot`` (both or neither): the target of this evaluation, the
    /// desired density and its time derivative at the grid's nodes (shape (mesh,) * dim, agents
    /// per domain volume, as a controller's ``TickState`` carries them) in place of the
    /// snapshot's. With them, a controller that returns these velocities drives a trial
    /// exactly as the built-in law does, bit for bit (see ``Controller.for_trial``).
    #[pyo3(signature = (positions = None, out = None, rho_d = None, rho_d_dot = None))]
    fn velocities<'py>(
        &mut self,
        py: Python<'py>,
        positions: Option<PyArrayLike2<'py, f64, AllowTypeChange>>,
        out: Option<Bound<'py, PyArray2<f64>>>,
        rho_d: Option<PyReadonlyArrayDyn<'py, f64>>,
        rho_d_dot: Option<PyReadonlyArrayDyn<'py, f64>>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let positions = self.own_positions(py, positions)?;
        let nodes = self.input.mesh.pow(self.input.dim as u32);
        let field = |name: &str, a: &PyReadonlyArrayDyn<'py, f64>| -> PyResult<Vec<f64>> {
            if a.len() != nodes {
                return Err(ConfigError::new_err(format!(
                    "{name}: needs mesh^dim = {nodes} values, got {}",
                    a.len()
                )));
            }
            Ok(a.as_array().iter().copied().collect())
        };
        match (rho_d, rho_d_dot) {
            (None, None) => self.velocities_of(py, &positions, out, None),
            (Some(a), Some(b)) => {
                let (a, b) = (field("rho_d", &a)?, field("rho_d_dot", &b)?);
                self.velocities_of(py, &positions, out, Some((&a, &b)))
            }
            _ => Err(ConfigError::new_err(
                "rho_d, rho_d_dot: give both or neither",
            )),
        }
    }

    /// interaction(positions=None) -> ndarray
    ///
    /// The direct interaction sums sum_k f(x_i - x_k) over the kernel's periodic images at
    /// ``positions`` ((N, dim), domain units), as an (N, dim) array in domain units per unit
    /// time (what ``swarmlab control --snapshot`` reports as ``interaction``). GIL released.
    #[pyo3(signature = (positions = None))]
    fn interaction<'py>(
        &mut self,
        py: Python<'py>,
        positions: Option<PyArrayLike2<'py, f64, AllowTypeChange>>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let positions = self.own_positions(py, positions)?;
        self.interaction_of(py, &positions)
    }

    /// evaluate(positions=None) -> dict
    ///
    /// One evaluation as ``swarmlab control --snapshot`` prints it: ``velocities`` and
    /// ``interaction`` ((N, dim) arrays), ``l2_error_sq`` (||rho_d - rho||^2, agents^2 per
    /// domain volume) and ``kl`` (KL divergence, nats).
    #[pyo3(signature = (positions = None))]
    fn evaluate<'py>(
        &mut self,
        py: Python<'py>,
        positions: Option<PyArrayLike2<'py, f64, AllowTypeChange>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let p = self.own_positions(py, positions)?;
        let out = PyDict::new(py);
        out.set_item("velocities", self.velocities_of(py, &p, None, None)?)?;
        out.set_item("interaction", self.interaction_of(py, &p)?)?;
        out.set_item("l2_error_sq", self.l2_error_sq())?;
        out.set_item("kl", self.kl())?;
        Ok(out)
    }

    /// ||rho_d - rho||^2 over the domain at the last evaluation (agents^2 per domain volume),
    /// None before the first.
    #[getter]
    fn l2_error_sq(&self) -> Option<f64> {
        self.planned.as_ref().map(|c| c.controller().l2_error_sq())
    }

    /// KL divergence of rho from rho_d at the last evaluation (nats), None before the first.
    #[getter]
    fn kl(&self) -> Option<f64> {
        self.planned.as_ref().map(|c| c.controller().kl())
    }

    /// metrics() -> dict: ``l2_error_sq`` and ``kl`` of the last evaluation.
    fn metrics<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let out = PyDict::new(py);
        out.set_item("l2_error_sq", self.l2_error_sq())?;
        out.set_item("kl", self.kl())?;
        Ok(out)
    }

    /// density() -> ndarray: the estimated density rho of the last evaluation at the grid
    /// nodes, shape (mesh,) * dim, indexed [i_x, i_y, i_z] (agents per domain volume).
    fn density<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, |c| c.controller().rho().to_vec())
    }

    /// desired_density() -> ndarray: rho_d at the grid nodes for the swarm size of the last
    /// evaluation, shape (mesh,) * dim (agents per domain volume).
    fn desired_density<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, |c| c.controller().rho_d().to_vec())
    }

    /// velocity_field() -> ndarray: U = w / max(rho, floor) at the grid nodes of the last
    /// evaluation, shape (dim,) + (mesh,) * dim (domain units per unit time).
    fn velocity_field<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let Some(c) = self.planned.as_mut() else {
            return Err(pyo3::exceptions::PyRuntimeError::new_err(
                "no evaluation yet: call velocities() first",
            ));
        };
        let mut shape = vec![self.input.dim];
        shape.extend(std::iter::repeat_n(self.input.mesh, self.input.dim));
        let flat: Vec<f64> = c
            .controller_mut()
            .velocity_field()
            .into_iter()
            .flatten()
            .collect();
        let a = Array::from_shape_vec(IxDyn(&shape), flat)
            .map_err(|e| pyo3::exceptions::PyRuntimeError::new_err(e.to_string()))?;
        Ok(a.into_pyarray(py).into_any())
    }

    /// nodes() -> ndarray: the grid node coordinates along every axis, -pi + j 2 pi / mesh
    /// (domain units), shape (mesh,).
    fn nodes<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        let grid = swarmlab::continuum::Grid::new(self.input.dim, self.input.mesh);
        let v: Vec<f64> = (0..self.input.mesh).map(|j| grid.node(j)).collect();
        v.into_pyarray(py).into_any()
    }

    /// Spatial dimension (1..=3).
    #[getter]
    fn dim(&self) -> usize {
        self.input.dim
    }

    /// Grid nodes per axis.
    #[getter]
    fn mesh(&self) -> usize {
        self.input.mesh
    }

    /// The swarm size the controller is planned for (None before the first evaluation).
    #[getter]
    fn agents(&self) -> Option<usize> {
        self.planned.as_ref().map(|c| c.agents())
    }

    fn __repr__(&self) -> String {
        format!(
            "Controller(dim={}, mesh={}, kp={}, law={:?}, bandwidth={})",
            self.input.dim,
            self.input.mesh,
            self.input.kp,
            self.input.law.to_string(),
            self.input.bandwidth
        )
    }
}
