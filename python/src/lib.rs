//! `trajbench._native`: the Python binding of the trajbench library (pyo3 + numpy).
//!
//! Conversion only: every number comes from the Rust library through the same calls
//! the command line makes (`Problem::feedback(..).breakdown` for `eval`, `design` for
//! `synthesize`, `solve_open_loop` for `openloop`, ...), so the two agree to the bit.
//! The Pythonic shape (dataclasses, pandas, keyword checks) is `trajbench/__init__.py`.
//!
//! Long calls release the GIL; a design re-attaches once per iteration to run the
//! callback and to check for Ctrl-C, and stops through its own
//! [`StopToken`](trajbench::solvers::StopToken); `openloop`, `compare` and `sweep` run
//! on a thread of their own while Python's thread checks for Ctrl-C ([`interruptible`])
//! and sets theirs.

use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray2, PyReadonlyArray2};
use pyo3::exceptions::{PyKeyboardInterrupt, PyStopIteration, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyList, PyString, PyTuple};
use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Instant;
use trajbench::baseline::{solve_open_loop, OpenLoopMethod, OpenLoopOptions, ShootingCoordinates, OPTIONS};
use trajbench::linalg::ColMat;
use trajbench::model::{jacobian_error, second_derivative_error, Dynamics, Rk4, VectorField};
use trajbench::objective::{FeedbackGain, GainObjective, InfiniteHorizon, NonlinearFeedback};
use trajbench::problem::Problem as Core;
use trajbench::solvers::{Method, Record, StopToken, Termination};
use trajbench::synthesis::{self, Design, Overrides, Starts};

pyo3::create_exception!(
    _native,
    Error,
    PyValueError,
    "A bad input or a failed run, with the command line's one-line message."
);

/// The library's error as `trajbench.Error`; an error of the named options (settings,
/// open-loop options, compare settings) names the Python keyword instead.
fn err(e: trajbench::Error) -> PyErr {
    let e = match e {
        trajbench::Error::Invalid {
            source_name,
            field,
            message,
        } if source_name == synthesis::OVERRIDES || source_name == OPTIONS || source_name == trajbench::studies::comparison::COMPARE => {
            trajbench::Error::invalid("keyword", field, message)
        }
        other => other,
    };
    Error::new_err(e.to_string())
}

fn bad(field: &str, message: impl Into<String>) -> PyErr {
    err(trajbench::Error::invalid("keyword", field, message))
}

/// How often a call [`interruptible`] runs lets Python's signal handlers run: the
/// longest a Ctrl-C waits before the run is asked to stop.
const SIGNAL_POLL: std::time::Duration = std::time::Duration::from_millis(50);

/// Runs `work` (a run watching `token`) on a thread of its own while the calling
/// thread, Python's, waits for it without the GIL and every [`SIGNAL_POLL`] takes the
/// GIL back to run the signal handlers (Python runs them on its main thread only, so a
/// run on this thread could not see Ctrl-C). A `KeyboardInterrupt` requests `token`:
/// the run ends after its current iteration and its result comes back with `true`. Any
/// other exception a handler raises also stops the run, and is returned once it has
/// ended. Nothing computed is lost either way.
fn interruptible<T: Send>(py: Python<'_>, token: &StopToken, work: impl FnOnce() -> T + Send) -> PyResult<(T, bool)> {
    use std::sync::mpsc::{channel, RecvTimeoutError};
    let (done, mut finished) = channel::<()>();
    std::thread::scope(|scope| {
        let worker = scope.spawn(move || {
            // A Python thread state for the whole run (attach, then detach around the
            // work): a callable the run calls (a nonlinear plant's f, thousands of
            // times) then re-takes the GIL on it instead of creating and destroying a
            // thread state per call (which made the pendulum tests' designs on a
            // Python f take 12 s instead of 2.4 s; with it they take what they did on
            // Python's own thread).
            let value = Python::attach(|py| py.detach(work));
            let _ = done.send(());
            value
        });
        let (mut interrupted, mut failure) = (false, None);
        loop {
            // The receiver moves in and out: the closure that runs without the GIL
            // must be Send, and a Receiver is not Sync.
            let (waited, back) = py.detach(move || (finished.recv_timeout(SIGNAL_POLL), finished));
            finished = back;
            if !matches!(waited, Err(RecvTimeoutError::Timeout)) {
                break;
            }
            if interrupted || failure.is_some() {
                continue;
            }
            if let Err(e) = py.check_signals() {
                if e.is_instance_of::<PyKeyboardInterrupt>(py) {
                    interrupted = true;
                } else {
                    failure = Some(e);
                }
                token.request();
            }
        }
        // Without the GIL: the worker takes it once more as it leaves its thread state.
        let value = py
            .detach(move || worker.join())
            .unwrap_or_else(|panic| std::panic::resume_unwind(panic));
        match failure {
            Some(e) => Err(e),
            None => Ok((value, interrupted)),
        }
    })
}

/// A certificate as a Python dict, or `KeyboardInterrupt` when Ctrl-C ended it (it has
/// no partial result: the Hessian was not formed).
fn certificate_or_interrupt<'py>(
    py: Python<'py>,
    v: trajbench::Result<serde_json::Value>,
    interrupted: bool,
) -> PyResult<Bound<'py, PyAny>> {
    if interrupted {
        return Err(PyKeyboardInterrupt::new_err("certify: interrupted before the Hessian was formed"));
    }
    py_of_json(py, &v.map_err(err)?)
}

/// A Python value (dict, list, tuple, str, bool, int, float) as a TOML value.
fn toml_of(ob: &Bound<'_, PyAny>, path: &str) -> PyResult<toml::Value> {
    if ob.is_instance_of::<PyBool>() {
        return Ok(toml::Value::Boolean(ob.extract()?));
    }
    if ob.is_instance_of::<PyInt>() {
        return match ob.extract::<i64>() {
            Ok(i) => Ok(toml::Value::Integer(i)),
            Err(_) => Ok(toml::Value::Float(ob.extract::<f64>()?)),
        };
    }
    if ob.is_instance_of::<PyFloat>() {
        return Ok(toml::Value::Float(ob.extract()?));
    }
    if ob.is_instance_of::<PyString>() {
        return Ok(toml::Value::String(ob.extract()?));
    }
    if let Ok(d) = ob.cast::<PyDict>() {
        let mut t = toml::Table::new();
        for (k, v) in d.iter() {
            let k: String = k.extract().map_err(|_| bad(path, "expected a dict with string keys"))?;
            let sub = if path.is_empty() { k.clone() } else { format!("{path}.{k}") };
            if v.is_none() {
                continue;
            }
            t.insert(k, toml_of(&v, &sub)?);
        }
        return Ok(toml::Value::Table(t));
    }
    if ob.is_instance_of::<PyList>() || ob.is_instance_of::<PyTuple>() {
        let items: Vec<Bound<'_, PyAny>> = ob.try_iter()?.collect::<PyResult<_>>()?;
        let vals = items.iter().map(|v| toml_of(v, path)).collect::<PyResult<Vec<_>>>()?;
        return Ok(toml::Value::Array(vals));
    }
    // numpy scalars and the like
    if let Ok(x) = ob.extract::<f64>() {
        return Ok(toml::Value::Float(x));
    }
    Err(bad(
        path,
        format!(
            "expected numbers, lists, dicts or strings, found a {}",
            ob.get_type().name().map(|n| n.to_string()).unwrap_or_default()
        ),
    ))
}

/// A JSON value as a Python object (null is None).
fn py_of_json<'py>(py: Python<'py>, v: &serde_json::Value) -> PyResult<Bound<'py, PyAny>> {
    Ok(match v {
        serde_json::Value::Null => py.None().into_bound(py),
        serde_json::Value::Bool(b) => PyBool::new(py, *b).to_owned().into_any(),
        serde_json::Value::Number(n) => match (n.as_i64(), n.as_f64()) {
            (Some(i), _) if !n.is_f64() => i.into_pyobject(py)?.into_any(),
            (_, Some(x)) => PyFloat::new(py, x).into_any(),
            _ => py.None().into_bound(py),
        },
        serde_json::Value::String(s) => PyString::new(py, s).into_any(),
        serde_json::Value::Array(a) => {
            let l = PyList::empty(py);
            for x in a {
                l.append(py_of_json(py, x)?)?;
            }
            l.into_any()
        }
        serde_json::Value::Object(m) => {
            let d = PyDict::new(py);
            for (k, x) in m {
                d.set_item(k, py_of_json(py, x)?)?;
            }
            d.into_any()
        }
    })
}

/// States (points, nx) and inputs (points, nu) of a trajectory, time-major.
type StatesInputs<'py> = (Bound<'py, PyArray2<f64>>, Bound<'py, PyArray2<f64>>);

/// A column-major matrix as a (rows, cols) float64 array.
fn array<'py>(py: Python<'py>, m: &ColMat) -> Bound<'py, PyArray2<f64>> {
    Array2::from_shape_fn((m.rows, m.cols), |(i, j)| m.get(i, j)).into_pyarray(py)
}

/// Time-major rows of a column-major `n x points` matrix: a (points, n) array.
fn rows_of<'py>(py: Python<'py>, m: &ColMat) -> Bound<'py, PyArray2<f64>> {
    let a = Array2::from_shape_vec((m.cols, m.rows), m.data.clone()).expect("cols x rows holds the data");
    a.into_pyarray(py)
}

/// Any 2-D float64 array (C, Fortran or strided) as a column-major matrix.
fn matrix_of(a: &PyReadonlyArray2<'_, f64>) -> ColMat {
    let v = a.as_array();
    let (r, c) = v.dim();
    let mut data = Vec::with_capacity(r * c);
    for j in 0..c {
        for i in 0..r {
            data.push(v[[i, j]]);
        }
    }
    ColMat { rows: r, cols: c, data }
}

fn record_dict<'py>(py: Python<'py>, r: &Record) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("iteration", r.iteration)?;
    d.set_item("J", r.cost)?;
    d.set_item("gradient_norm", r.gradient_norm)?;
    d.set_item("step_norm", r.step_norm)?;
    d.set_item("evaluations", r.evaluations)?;
    d.set_item("diverged_trials", r.diverged_trials)?;
    d.set_item("seconds", r.seconds)?;
    d.set_item("note", &r.note)?;
    Ok(d)
}

/// The iteration log as columns: a dict of equal-length lists.
fn log_columns<'py>(py: Python<'py>, log: &[Record]) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("iteration", log.iter().map(|r| r.iteration).collect::<Vec<_>>())?;
    d.set_item("J", log.iter().map(|r| r.cost).collect::<Vec<_>>())?;
    d.set_item("gradient_norm", log.iter().map(|r| r.gradient_norm).collect::<Vec<_>>())?;
    d.set_item("step_norm", log.iter().map(|r| r.step_norm).collect::<Vec<_>>())?;
    d.set_item("evaluations", log.iter().map(|r| r.evaluations).collect::<Vec<_>>())?;
    d.set_item("diverged_trials", log.iter().map(|r| r.diverged_trials).collect::<Vec<_>>())?;
    d.set_item("seconds", log.iter().map(|r| r.seconds).collect::<Vec<_>>())?;
    d.set_item("note", log.iter().map(|r| r.note.clone()).collect::<Vec<_>>())?;
    Ok(d)
}

/// A validated problem, with the objectives it has built (one per start selection).
#[pyclass(frozen, name = "Problem", module = "trajbench._native")]
struct Problem {
    core: Arc<Core>,
    feedback: Mutex<HashMap<Option<usize>, Arc<FeedbackGain>>>,
    dynamics: Mutex<HashMap<Option<usize>, Arc<NonlinearFeedback>>>,
    infinite: Mutex<HashMap<Option<usize>, Arc<InfiniteHorizon>>>,
}

impl Problem {
    fn new(core: Core) -> Self {
        Problem {
            core: Arc::new(core),
            feedback: Mutex::new(HashMap::new()),
            dynamics: Mutex::new(HashMap::new()),
            infinite: Mutex::new(HashMap::new()),
        }
    }

    /// J_h through the problem's own plant, LTI or `[dynamics]` (each objective built
    /// once per start selection).
    fn cost_of(&self, start: Option<usize>) -> PyResult<Arc<dyn GainObjective>> {
        if self.core.nonlinear.is_none() {
            return Ok(self.feedback_of(start)?);
        }
        let mut cache = self.dynamics.lock().map_err(|_| Error::new_err("problem cache poisoned"))?;
        if let Some(f) = cache.get(&start) {
            return Ok(f.clone());
        }
        let f = Arc::new(self.core.dynamics_feedback(start).map_err(err)?);
        cache.insert(start, f.clone());
        Ok(f)
    }

    fn feedback_of(&self, start: Option<usize>) -> PyResult<Arc<FeedbackGain>> {
        let mut cache = self.feedback.lock().map_err(|_| Error::new_err("problem cache poisoned"))?;
        if let Some(f) = cache.get(&start) {
            return Ok(f.clone());
        }
        let f = Arc::new(self.core.feedback(start).map_err(err)?);
        cache.insert(start, f.clone());
        Ok(f)
    }

    fn infinite_of(&self, start: Option<usize>) -> PyResult<Arc<InfiniteHorizon>> {
        let mut cache = self.infinite.lock().map_err(|_| Error::new_err("problem cache poisoned"))?;
        if let Some(f) = cache.get(&start) {
            return Ok(f.clone());
        }
        let f = Arc::new(self.core.infinite_horizon(start).map_err(err)?);
        cache.insert(start, f.clone());
        Ok(f)
    }

    fn gain(&self, k: &PyReadonlyArray2<'_, f64>) -> PyResult<ColMat> {
        let k = matrix_of(k);
        self.core.check_gain(&k, "K").map_err(err)?;
        Ok(k)
    }

    fn check_start(&self, start: Option<usize>) -> PyResult<()> {
        if let Some(i) = start {
            self.core.start_at(i).map_err(err)?;
        }
        Ok(())
    }
}

#[pymethods]
impl Problem {
    /// Reads and validates a problem file (TOML).
    #[staticmethod]
    fn load(py: Python<'_>, path: PathBuf) -> PyResult<Self> {
        let core = py.detach(|| Core::load(&path)).map_err(err)?;
        Ok(Problem::new(core))
    }

    /// A problem from a dict shaped like a problem file; `source` names it in errors,
    /// `base` is the folder its `{ file = ... }` entries are relative to.
    #[staticmethod]
    fn from_value(py: Python<'_>, value: &Bound<'_, PyAny>, source: &str, base: PathBuf) -> PyResult<Self> {
        let v = toml_of(value, "")?;
        let source = source.to_string();
        let core = py.detach(move || Core::from_value(v, &source, &base)).map_err(err)?;
        Ok(Problem::new(core))
    }

    #[getter]
    fn name(&self) -> String {
        self.core.name.clone()
    }
    #[getter]
    fn source(&self) -> String {
        self.core.source.clone()
    }
    #[getter]
    fn nx(&self) -> usize {
        self.core.nx()
    }
    #[getter]
    fn nu(&self) -> usize {
        self.core.nu()
    }
    #[getter]
    fn ny(&self) -> usize {
        self.core.ny()
    }
    #[getter]
    fn steps(&self) -> usize {
        self.core.steps()
    }
    #[getter]
    fn step(&self) -> f64 {
        self.core.step
    }
    #[getter]
    fn horizon(&self) -> f64 {
        if self.core.infinite {
            f64::INFINITY
        } else {
            self.core.horizon
        }
    }
    #[getter]
    fn infinite(&self) -> bool {
        self.core.infinite
    }
    /// True for a nonlinear plant written in the file (`[dynamics]`).
    #[getter]
    fn has_dynamics(&self) -> bool {
        self.core.nonlinear.is_some()
    }
    #[getter]
    fn description(&self) -> String {
        self.core.describe()
    }
    #[getter]
    fn cost_names(&self) -> Vec<String> {
        self.core.costs().names()
    }
    /// Design starts, one row per start (absolute states).
    #[getter]
    fn starts<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let (m, nx) = (self.core.starts.len(), self.core.nx());
        Array2::from_shape_fn((m, nx), |(i, j)| self.core.starts[i][j]).into_pyarray(py)
    }
    /// Held-out starts, one row per start.
    #[getter]
    fn holdout<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let (m, nx) = (self.core.holdout.len(), self.core.nx());
        Array2::from_shape_fn((m, nx), |(i, j)| self.core.holdout[i][j]).into_pyarray(py)
    }
    /// The gain structure: "symmetric" (a team's tied blocks), "mask" (a 0/1 mask) or
    /// "full".
    #[getter]
    fn structure(&self) -> &'static str {
        match (&self.core.synthesis.ties, &self.core.synthesis.mask) {
            (Some(_), _) => "symmetric",
            (None, Some(_)) => "mask",
            (None, None) => "full",
        }
    }

    /// The same problem with another gain structure: "full", or for a robot team
    /// "graph" (the decentralised mask) or "symmetric" (one own-robot block, one block
    /// on the other robots); what `--mask` does on the command line.
    fn with_structure(&self, name: &str) -> PyResult<Self> {
        let core = self.core.as_ref().clone().with_structure(name).map_err(err)?;
        Ok(Problem::new(core))
    }

    /// The same problem with every Hessian-vector product on all states (`on`), or on
    /// the states its base pass reaches (the default): what `--all-state-products` does
    /// on the command line (the products agree to round-off; on a stiff problem a
    /// second-order method's path may differ).
    #[pyo3(signature = (on=true))]
    fn with_all_state_products(&self, on: bool) -> Self {
        let mut core = self.core.as_ref().clone();
        core.synthesis.all_state_products = on;
        Problem::new(core)
    }

    /// The same problem with another `[solver]` table: a dict shaped like the problem
    /// file's, e.g. `{"newton_tr": {"max_cg": 100}, "memory": 5}` (keys in
    /// problems/README.md; absent keys take the methods' defaults). Every value is
    /// checked now, as from a file; synthesize's keywords still win over it.
    fn with_solver(&self, table: &Bound<'_, PyDict>) -> PyResult<Self> {
        // Through TOML, as a file's table: the same types (inf and nan included) and errors.
        let section: trajbench::problem::SolverSection = toml_of(table.as_any(), "solver")?
            .try_into()
            .map_err(|e: toml::de::Error| PyValueError::new_err(format!("with_solver: solver: {}", e.message())))?;
        let mut core = self.core.as_ref().clone();
        core.synthesis.solver = Default::default();
        synthesis::with_solver_section(synthesis::settings_of(&core).map_err(err)?, &section, "with_solver").map_err(err)?;
        core.synthesis.solver = section;
        Ok(Problem::new(core))
    }

    /// The mask of free gain entries (nu, ny), or None when every entry is free.
    #[getter]
    fn mask<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray2<bool>>> {
        let (nu, ny) = self.core.gain_shape();
        self.core
            .synthesis
            .mask
            .as_ref()
            .map(|m| Array2::from_shape_fn((nu, ny), |(i, j)| m[i + j * nu]).into_pyarray(py))
    }

    /// The problem's initial gain (from its file).
    fn initial_gain<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        Ok(array(py, &self.core.initial_gain().map_err(err)?))
    }

    /// A named gain: zero, lqr or relaxation (masked like a design's start).
    #[pyo3(signature = (name, start=None))]
    fn named_gain<'py>(&self, py: Python<'py>, name: &str, start: Option<usize>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let core = self.core.clone();
        let n = name.to_string();
        match py.detach(move || synthesis::named_gain(&core, &n, start)).map_err(err)? {
            Some(k) => Ok(array(py, &k)),
            None => Err(bad("init", format!("expected zero, lqr, relaxation or an array, found `{name}`"))),
        }
    }

    /// J_h (and J_inf) of a gain: the numbers of `trajbench eval --format json`.
    #[pyo3(signature = (k, start=None, infinite=false))]
    fn evaluate<'py>(
        &self,
        py: Python<'py>,
        k: PyReadonlyArray2<'py, f64>,
        start: Option<usize>,
        infinite: bool,
    ) -> PyResult<Bound<'py, PyDict>> {
        let gain = self.gain(&k)?;
        self.check_start(start)?;
        let d = PyDict::new(py);
        let indices: Vec<usize> = match start {
            Some(i) => vec![i],
            None => (0..self.core.starts.len()).collect(),
        };
        d.set_item("indices", indices)?;
        if !self.core.infinite {
            let fb = self.cost_of(start)?;
            let b = py.detach(|| fb.breakdown(&gain));
            if self.core.nonlinear.is_some() {
                // As `trajbench eval`: the linearisation's J beside the plant's.
                let linear = self.core.linearised();
                let j = py
                    .detach(|| linear.feedback(start).map(|f| f.breakdown(&gain).total))
                    .map_err(err)?;
                d.set_item("J_linearised", j)?;
            }
            d.set_item("J", b.total)?;
            d.set_item("parts", b.parts.clone())?;
            d.set_item("start_J", b.starts.iter().map(|e| e.total).collect::<Vec<_>>())?;
            d.set_item("start_parts", b.starts.iter().map(|e| e.parts.clone()).collect::<Vec<_>>())?;
            d.set_item("diverged_at", b.starts.iter().map(|e| e.diverged_at).collect::<Vec<_>>())?;
            d.set_item("diverged", b.diverged())?;
        }
        if self.core.infinite || infinite {
            let ih = self.infinite_of(start)?;
            let e = py.detach(|| ih.evaluate(&gain, None)).map_err(err)?;
            if self.core.infinite {
                d.set_item("J", e.total)?;
            }
            d.set_item("J_inf", e.total)?;
            d.set_item("start_J_inf", e.starts.clone())?;
            d.set_item("abscissa", e.abscissa)?;
            d.set_item("unstable", e.unstable())?;
        }
        Ok(d)
    }

    /// `(J, H V)`: the Hessian of J (J_h, or J_inf for an infinite-horizon problem) at K
    /// times the direction V, both over every entry of K (nu, ny); with `gauss_newton`,
    /// the methods' positive semidefinite Gauss-Newton model instead of the exact
    /// Hessian. Raises where the closed loop diverges (J_h) or is not Hurwitz (J_inf).
    #[pyo3(signature = (k, v, start=None, gauss_newton=false))]
    fn hessian_product<'py>(
        &self,
        py: Python<'py>,
        k: PyReadonlyArray2<'py, f64>,
        v: PyReadonlyArray2<'py, f64>,
        start: Option<usize>,
        gauss_newton: bool,
    ) -> PyResult<(f64, Bound<'py, PyArray2<f64>>)> {
        use trajbench::objective::Curvature;
        let gain = self.gain(&k)?;
        let direction = self.gain(&v)?;
        self.check_start(start)?;
        let curvature = if gauss_newton { Curvature::GaussNewton } else { Curvature::Exact };
        if self.core.infinite {
            let ih = self.infinite_of(start)?;
            let (j, h) = py.detach(|| ih.hessian_product_full(&gain, &direction, curvature)).map_err(err)?;
            return Ok((j, array(py, &ColMat::from_nalgebra(&h))));
        }
        let fb = self.cost_of(start)?;
        let (nu, ny) = self.core.gain_shape();
        let mut out = ColMat::zeros(nu, ny);
        let j = py
            .detach(|| fb.hessian_product_full(&gain, &direction, curvature, &mut out))
            .map_err(err)?;
        Ok((j, array(py, &out)))
    }

    /// dJ/dK over every entry of K (nu, ny): of J_h, or of J_inf for an
    /// infinite-horizon problem (raises when the loop is not stable).
    #[pyo3(signature = (k, start=None))]
    fn gradient<'py>(
        &self,
        py: Python<'py>,
        k: PyReadonlyArray2<'py, f64>,
        start: Option<usize>,
    ) -> PyResult<(f64, Bound<'py, PyArray2<f64>>)> {
        let gain = self.gain(&k)?;
        self.check_start(start)?;
        let (nu, ny) = self.core.gain_shape();
        if self.core.infinite {
            let ih = self.infinite_of(start)?;
            let mut g = nalgebra::DMatrix::zeros(nu, ny);
            let e = py.detach(|| ih.evaluate(&gain, Some(&mut g))).map_err(err)?;
            if e.unstable() {
                return Err(err(trajbench::Error::invalid(
                    "K",
                    "J_inf",
                    format!(
                        "J_inf is infinite: A - B K C is not Hurwitz (an eigenvalue has real part {:.6e} >= 0)",
                        e.abscissa
                    ),
                )));
            }
            let out = Array2::from_shape_fn((nu, ny), |(i, j)| g[(i, j)]).into_pyarray(py);
            return Ok((e.total, out));
        }
        let fb = self.cost_of(start)?;
        let mut g = ColMat::zeros(nu, ny);
        let j = py.detach(|| fb.cost_and_full_gradient(&gain, &mut g));
        Ok((j, array(py, &g)))
    }

    /// The closed loop from design start `start`: states (steps+1, nx) and inputs
    /// (steps+1, nu), absolute.
    #[pyo3(signature = (k, start=0))]
    fn simulate<'py>(&self, py: Python<'py>, k: PyReadonlyArray2<'py, f64>, start: usize) -> PyResult<StatesInputs<'py>> {
        let gain = self.gain(&k)?;
        self.check_start(Some(start))?;
        let fb = self.cost_of(Some(start))?;
        let mut t = py.detach(|| fb.trajectories(&gain));
        let t = t.pop().ok_or_else(|| Error::new_err("no trajectory"))?;
        Ok((rows_of(py, &t.states), rows_of(py, &t.inputs)))
    }

    /// One static-feedback design (`trajbench synthesize`). `callback(record)` runs after
    /// every iteration; returning True or raising StopIteration ends the run there.
    #[pyo3(signature = (method="bfgs", init=None, start=None, tol=None, rule=None, gradient_tol=None, max_iter=None, time_limit=None, memory=None, line_search=None, scale=None, then_infinite=false, certify=false, escapes=None, callback=None))]
    #[allow(clippy::too_many_arguments)]
    fn synthesize<'py>(
        &self,
        py: Python<'py>,
        method: &str,
        init: Option<&Bound<'py, PyAny>>,
        start: Option<usize>,
        tol: Option<f64>,
        rule: Option<String>,
        gradient_tol: Option<f64>,
        max_iter: Option<u64>,
        time_limit: Option<f64>,
        memory: Option<usize>,
        line_search: Option<String>,
        scale: Option<String>,
        then_infinite: bool,
        certify: bool,
        escapes: Option<usize>,
        callback: Option<Py<PyAny>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let core = self.core.clone();
        if escapes.is_some() && !certify {
            return Err(bad(
                "escapes",
                "restarts designs that certify=True finds to be saddles; add certify=True",
            ));
        }
        if escapes.is_some() && (then_infinite || core.infinite) {
            return Err(bad(
                "escapes",
                "restarts finite-horizon designs from their saddles; this design ends on J_inf (certify=True certifies it without restarts)",
            ));
        }
        let escapes = escapes.unwrap_or(synthesis::MAX_ESCAPES);
        let method: Method = method.parse().map_err(|m: String| bad("method", m))?;
        let overrides = Overrides {
            tol,
            rule,
            gradient_tol,
            max_iter,
            memory,
            line_search,
            time_limit,
            scale,
        };
        let token = StopToken::new();
        let st = synthesis::settings_with(&core, &overrides).map_err(err)?.with_stop(token.clone());
        self.check_start(start)?;
        let initial: Option<ColMat> = match init {
            None => None,
            Some(v) if v.is_instance_of::<PyString>() => {
                let name: String = v.extract()?;
                let c = core.clone();
                match py.detach(move || synthesis::named_gain(&c, &name, start)).map_err(err)? {
                    Some(k) => Some(k),
                    None => {
                        return Err(bad(
                            "init",
                            format!("expected zero, lqr, relaxation or an array, found `{}`", v.extract::<String>()?),
                        ))
                    }
                }
            }
            Some(v) => {
                let a: PyReadonlyArray2<'py, f64> = v.extract().map_err(|_| bad("init", "expected a (nu, ny) float array or a name"))?;
                let k = self.gain(&a)?;
                Some(k)
            }
        };
        if then_infinite {
            self.infinite_of(start)?;
        }
        let starts = match start {
            Some(i) => Starts::One(i),
            None => Starts::All,
        };
        let failure: Mutex<Option<PyErr>> = Mutex::new(None);
        let interrupted = Mutex::new(false);
        // Every phase's records, as log.csv has them (warm-up, J_inf, escapes).
        let seen: Mutex<Vec<Record>> = Mutex::new(Vec::new());
        let mut sink = |r: &Record| {
            seen.lock().expect("log").push(r.clone());
            Python::attach(|py| {
                if let Err(e) = py.check_signals() {
                    if e.is_instance_of::<PyKeyboardInterrupt>(py) {
                        *interrupted.lock().expect("flag") = true;
                    } else {
                        *failure.lock().expect("slot") = Some(e);
                    }
                    token.request();
                    return;
                }
                if let Some(cb) = &callback {
                    let arg = match record_dict(py, r) {
                        Ok(d) => d,
                        Err(e) => {
                            *failure.lock().expect("slot") = Some(e);
                            token.request();
                            return;
                        }
                    };
                    match cb.call1(py, (arg,)) {
                        Ok(v) => {
                            if v.bind(py).is_truthy().unwrap_or(false) {
                                token.request();
                            }
                        }
                        Err(e) if e.is_instance_of::<PyStopIteration>(py) => token.request(),
                        Err(e) => {
                            if e.is_instance_of::<PyKeyboardInterrupt>(py) {
                                *interrupted.lock().expect("flag") = true;
                            } else {
                                *failure.lock().expect("slot") = Some(e);
                            }
                            token.request();
                        }
                    }
                }
            })
        };
        let c = core.clone();
        // A certificate, or why there is none, as the summary has it.
        let certificate_json = |c: std::result::Result<serde_json::Value, String>| match c {
            Ok(cert) => serde_json::json!({ "certificate": cert }),
            Err(e) => serde_json::json!({ "certificate": null, "certificate_error": e }),
        };
        let run = || -> trajbench::Result<(Design, Option<serde_json::Value>)> {
            if then_infinite || c.infinite {
                let d = if then_infinite {
                    synthesis::design_then_infinite(&c, method, starts, initial.as_ref(), &st, &mut sink)?
                } else {
                    synthesis::design(&c, method, starts, initial.as_ref(), &st, &mut sink)?
                };
                // The J_inf design's certificate, without restarts; a gain that does not
                // stabilise has none (and the design is returned all the same).
                let extra = certify.then(|| {
                    let cert = synthesis::certify_infinite_design(&c, &d, trajbench::studies::certificate::Hessian::Always, st.stop());
                    let mut v = certificate_json(cert.map(|c| serde_json::json!(c)).map_err(|e| e.to_string()));
                    v["escapes"] = serde_json::json!([]);
                    v
                });
                Ok((d, extra))
            } else if certify {
                // Certified, and restarted from saddles along their negative curvature.
                let r = synthesis::certified_design(&c, method, starts, initial.as_ref(), &st, escapes, &mut sink)?;
                let mut extra = certificate_json(r.certificate.map(|c| serde_json::json!(c)));
                extra["escapes"] = serde_json::json!(r.escapes);
                Ok((r.design, Some(extra)))
            } else {
                Ok((synthesis::design(&c, method, starts, initial.as_ref(), &st, &mut sink)?, None))
            }
        };
        // Ctrl-C is seen by the records' sink, after an iteration; a certificate has no
        // records, so with one Python's signals are polled while it runs (interruptible),
        // and its certificate stops before its next Hessian-vector product.
        let (result, polled) = if certify {
            interruptible(py, &token, run)?
        } else {
            (py.detach(run), false)
        };
        if let Some(e) = failure.lock().expect("slot").take() {
            return Err(e);
        }
        let (d, cert) = result.map_err(err)?;
        let uncertified = cert.as_ref().is_some_and(|v| v["certificate"].is_null());
        let out = PyDict::new(py);
        let mut summary = trajbench::report::design_json(&core, &d);
        if let serde_json::Value::Object(m) = &mut summary {
            m.insert("settings".into(), trajbench::report::settings_json(&st));
        }
        if let (Some(serde_json::Value::Object(extra)), serde_json::Value::Object(m)) = (cert, &mut summary) {
            m.extend(extra);
        }
        out.set_item("summary", py_of_json(py, &summary)?)?;
        out.set_item("K", array(py, &d.gain))?;
        out.set_item("J", d.breakdown.total)?;
        out.set_item("parts", d.breakdown.parts.clone())?;
        let log = std::mem::take(&mut *seen.lock().expect("log"));
        out.set_item("log", log_columns(py, &log)?)?;
        out.set_item("termination", d.outcome.termination.name())?;
        if let Some(e) = &d.infinite {
            out.set_item("J_inf", e.total)?;
        }
        let was_interrupted = *interrupted.lock().expect("flag") || polled;
        out.set_item(
            "interrupted",
            was_interrupted && (d.outcome.termination == Termination::Interrupted || uncertified),
        )?;
        Ok(out)
    }

    /// What a gain is: gradient, Hessian eigenvalues on the non-flat entries, verdict
    /// (`trajbench certify --format json`).
    #[pyo3(signature = (k, start=None, gradient_tol=1e-6, infinite=false))]
    fn certify<'py>(
        &self,
        py: Python<'py>,
        k: PyReadonlyArray2<'py, f64>,
        start: Option<usize>,
        gradient_tol: f64,
        infinite: bool,
    ) -> PyResult<Bound<'py, PyAny>> {
        let gain = self.gain(&k)?;
        self.check_start(start)?;
        let core = self.core.clone();
        let token = StopToken::new();
        let stop = token.clone();
        let (v, interrupted) = interruptible(py, &token, move || -> trajbench::Result<serde_json::Value> {
            let c = trajbench::studies::certificate::certify_gain(&core, &gain, start, infinite, None, gradient_tol, &stop)?;
            Ok(serde_json::to_value(&c)?)
        })?;
        certificate_or_interrupt(py, v, interrupted)
    }

    /// The optimised open-loop input of one start (`trajbench openloop`).
    #[pyo3(signature = (method="transcription", start=0, init="zero", tol=None, max_iter=20_000, memory=5, solver="lbfgs-inplace", coordinates="inputs", hessian="gauss-newton", rule=None))]
    #[allow(clippy::too_many_arguments)]
    fn openloop<'py>(
        &self,
        py: Python<'py>,
        method: &str,
        start: usize,
        init: &str,
        tol: Option<f64>,
        max_iter: u64,
        memory: usize,
        solver: &str,
        coordinates: &str,
        hessian: &str,
        rule: Option<String>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let m: OpenLoopMethod = method.parse().map_err(|e: String| bad("method", e))?;
        let o = OpenLoopOptions {
            start,
            init: init.into(),
            tol,
            max_iter,
            memory,
            solver: solver.into(),
            coordinates: coordinates.into(),
            rule,
            hessian: hessian.into(),
            stop: StopToken::new(),
        };
        let core = self.core.clone();
        let token = o.stop.clone();
        let (r, interrupted) = interruptible(py, &token, move || solve_open_loop(&core, m, &o))?;
        let r = r.map_err(err)?;
        let out = PyDict::new(py);
        out.set_item("interrupted", interrupted)?;
        out.set_item("summary", py_of_json(py, &trajbench::report::open_loop_json(&self.core, &r))?)?;
        out.set_item("J", r.cost)?;
        out.set_item("parts", r.parts.clone())?;
        out.set_item("inputs", rows_of(py, &r.inputs))?;
        out.set_item("states", rows_of(py, &r.states))?;
        if let Some(p) = &r.policy {
            // (steps+1) x nu x nx, K_k row by row.
            let (nu, nx) = (p.inputs.rows, p.states.rows);
            let gains: Vec<Vec<Vec<f64>>> = (0..p.points())
                .map(|k| {
                    let g = p.gain(k);
                    (0..nu).map(|i| (0..nx).map(|j| g[i + j * nu]).collect()).collect()
                })
                .collect();
            out.set_item("gains", gains)?;
        }
        let log = PyDict::new(py);
        log.set_item("iteration", r.log.iter().map(|l| l.0).collect::<Vec<_>>())?;
        log.set_item("J", r.log.iter().map(|l| l.1).collect::<Vec<_>>())?;
        log.set_item("seconds", r.log.iter().map(|l| l.2).collect::<Vec<_>>())?;
        out.set_item("log", log)?;
        Ok(out)
    }

    /// Feedback (`methods`, default bfgs and lbfgs) against open loop (`open_loop`,
    /// default transcription, shooting and ddp) and DDP's time-varying feedback on one
    /// start, each from zero and warm starts (`trajbench compare --trials 0`): one dict
    /// per row.
    /// With whether Ctrl-C stopped it (the rows then hold what each run had reached).
    /// `shooting_coordinates`: the shooting runs' parameters, `inputs` or `riccati`;
    /// `ddp_hessian`: DDP's stage Hessians, `gauss-newton` or `exact`.
    #[pyo3(signature = (start=0, max_iter=5000, methods=None, open_loop=None, shooting_coordinates="inputs", ddp_hessian="gauss-newton"))]
    #[allow(clippy::too_many_arguments)]
    fn compare<'py>(
        &self,
        py: Python<'py>,
        start: usize,
        max_iter: u64,
        methods: Option<Vec<String>>,
        open_loop: Option<Vec<String>>,
        shooting_coordinates: &str,
        ddp_hessian: &str,
    ) -> PyResult<(Bound<'py, PyList>, bool)> {
        if max_iter == 0 {
            return Err(bad("max_iter", "expected at least 1"));
        }
        self.check_start(Some(start))?;
        let core = self.core.clone();
        let coordinates: ShootingCoordinates = shooting_coordinates.parse().map_err(|e| bad("shooting_coordinates", e))?;
        let mut settings = trajbench::studies::CompareSettings::new(max_iter, 0)
            .map_err(err)?
            .with_shooting_coordinates(coordinates)
            .with_ddp_hessian(ddp_hessian.parse().map_err(|e: String| bad("ddp_hessian", e))?);
        if let Some(methods) = methods {
            let methods = methods
                .iter()
                .map(|m| m.parse::<Method>().map_err(|e| bad("methods", e)))
                .collect::<PyResult<Vec<_>>>()?;
            settings = settings.with_methods(&methods).map_err(err)?;
        }
        if let Some(open_loop) = open_loop {
            let open_loop = open_loop
                .iter()
                .map(|m| m.parse::<OpenLoopMethod>().map_err(|e| bad("open_loop", e)))
                .collect::<PyResult<Vec<_>>>()?;
            settings = settings.with_open_loop(&open_loop).map_err(err)?;
        }
        let token = StopToken::new();
        let settings = settings.with_stop(token.clone());
        let (c, interrupted) = interruptible(py, &token, move || trajbench::studies::compare(&core, start, &settings))?;
        let c = c.map_err(err)?;
        let l = PyList::empty(py);
        for r in &c.rows {
            let d = PyDict::new(py);
            d.set_item("kind", r.kind.name())?;
            d.set_item("method", &r.method)?;
            d.set_item("init", r.init)?;
            d.set_item("J", r.cost)?;
            d.set_item("iterations", r.iterations)?;
            d.set_item("evaluations", r.evaluations)?;
            d.set_item("seconds", r.seconds)?;
            d.set_item("termination", &r.termination)?;
            d.set_item("note", &r.note)?;
            d.set_item("result", r.result.clone())?;
            d.set_item("certificate", r.certificate.as_ref().map(|c| c.verdict.name()))?;
            d.set_item("rounding", r.rounding)?;
            l.append(d)?;
        }
        Ok((l, interrupted))
    }

    /// One design per start and method, on `jobs` threads (0: one per core;
    /// `trajbench sweep`): one dict per design, in (start, method) order, and whether
    /// Ctrl-C stopped it (the designs then begun are there, the last ones interrupted).
    #[pyo3(signature = (methods, tol=None, rule=None, max_iter=None, scale=None, jobs=1))]
    #[allow(clippy::too_many_arguments)]
    fn sweep<'py>(
        &self,
        py: Python<'py>,
        methods: Vec<String>,
        tol: Option<f64>,
        rule: Option<String>,
        max_iter: Option<u64>,
        scale: Option<String>,
        jobs: usize,
    ) -> PyResult<(Bound<'py, PyList>, bool)> {
        let methods = methods
            .iter()
            .map(|m| m.parse::<Method>().map_err(|e| bad("methods", e)))
            .collect::<PyResult<Vec<_>>>()?;
        if methods.is_empty() {
            return Err(bad("methods", "expected at least one method"));
        }
        let overrides = Overrides {
            tol,
            rule,
            max_iter,
            scale,
            ..Overrides::default()
        };
        let core = self.core.clone();
        let token = StopToken::new();
        let st = synthesis::settings_with(&core, &overrides).map_err(err)?.with_stop(token.clone());
        let plan = synthesis::SweepPlan::default();
        let (records, interrupted) = interruptible(py, &token, move || synthesis::sweep(&core, &methods, &st, jobs, &plan, &|_, _| {}))?;
        let records = records.map_err(err)?;
        let names = self.core.costs().names();
        let l = PyList::empty(py);
        for r in &records {
            let d = PyDict::new(py);
            d.set_item("key", &r.key)?;
            d.set_item("start", r.start)?;
            d.set_item("method", r.method.name())?;
            d.set_item("J", r.cost)?;
            for (n, v) in names.iter().zip(&r.parts) {
                d.set_item(n, *v)?;
            }
            d.set_item("iterations", r.iterations)?;
            d.set_item("evaluations", r.evaluations)?;
            d.set_item("diverged_trials", r.diverged_trials)?;
            d.set_item("resets", r.resets)?;
            d.set_item("seconds", r.seconds)?;
            d.set_item("termination", &r.termination)?;
            d.set_item("gradient_norm", r.gradient_norm)?;
            d.set_item("excited_abscissa", r.excited_abscissa)?;
            d.set_item("excited_radius", r.excited_radius)?;
            d.set_item("error", &r.error)?;
            l.append(d)?;
        }
        Ok((l, interrupted))
    }

    /// The COMPleib benchmark of this system (`trajbench benchmark`): its row of
    /// `benchmark.csv` as a dict, with the designs' gains `K_h` and `K_inf` (the files of
    /// `gains/`; None without the design), `interrupted` true when Ctrl-C cut it.
    #[pyo3(signature = (seconds=30.0, scale=None))]
    fn benchmark<'py>(&self, py: Python<'py>, seconds: f64, scale: Option<String>) -> PyResult<Bound<'py, PyAny>> {
        use trajbench::report::BenchmarkRecord;
        use trajbench::studies::{benchmark_problem, BenchmarkSettings};
        let mut b = BenchmarkSettings::standard()
            .map_err(err)?
            .with_time_limit(seconds)
            .map_err(|_| bad("seconds", format!("expected a finite number > 0, found {seconds}")))?;
        if let Some(scale) = scale {
            b = b.with_scale(scale.parse().map_err(|m: String| bad("scale", m))?);
        }
        let token = StopToken::new();
        let b = b.with_stop(token.clone());
        let core = self.core.clone();
        let (row, _) = interruptible(py, &token, move || benchmark_problem(&core, &b))?;
        let record = serde_json::to_value(BenchmarkRecord::from(&row)).map_err(|e| bad("benchmark", e.to_string()))?;
        let d = py_of_json(py, &record)?;
        d.set_item("K_h", row.finite_gain.as_ref().map(|k| array(py, k)))?;
        d.set_item("K_inf", row.infinite_gain.as_ref().map(|k| array(py, k)))?;
        Ok(d)
    }

    /// Seconds of `repeats` evaluations of `K` timed inside Rust (the reference of the
    /// Python overhead benchmark: the same call `evaluate` makes, without Python).
    #[pyo3(signature = (k, repeats, start=None))]
    fn time_evaluations(&self, py: Python<'_>, k: PyReadonlyArray2<'_, f64>, repeats: usize, start: Option<usize>) -> PyResult<Vec<f64>> {
        let gain = self.gain(&k)?;
        self.check_start(start)?;
        let fb = self.feedback_of(start)?;
        Ok(py.detach(|| {
            (0..repeats)
                .map(|_| {
                    let t = Instant::now();
                    std::hint::black_box(fb.breakdown(std::hint::black_box(&gain)));
                    t.elapsed().as_secs_f64()
                })
                .collect()
        }))
    }
}

/// A continuous plant `dx/dt = f(x, u)` given by Python callables: `f(x, u)` returns
/// `dx`, `jacobians(x, u)` returns `(A, B)`, and the optional `hessian(x, u, w, dx, du)`
/// returns `(hx, hu)`, the second derivatives of f contracted with `w` along `(dx, du)`
/// (float64 arrays; `trajbench/__init__.py` coerces what the user's functions return).
/// The first exception (or a result of the wrong shape) is kept and every later call
/// returns NaN, so the run in progress ends (a diverged pass) and the binding raises the
/// kept error afterwards.
struct PyField {
    nx: usize,
    nu: usize,
    f: Py<PyAny>,
    jacobians: Py<PyAny>,
    hessian: Option<Py<PyAny>>,
    error: Arc<Mutex<Option<PyErr>>>,
}

impl PyField {
    fn failed(&self) -> bool {
        self.error.lock().map_or(true, |e| e.is_some())
    }

    fn keep(&self, e: PyErr) {
        if let Ok(mut slot) = self.error.lock() {
            slot.get_or_insert(e);
        }
    }

    /// `f(x, u)` into `dx`.
    fn call_f(&self, py: Python<'_>, x: &[f64], u: &[f64], dx: &mut [f64]) -> PyResult<()> {
        let out = self
            .f
            .call1(py, (numpy::PyArray1::from_slice(py, x), numpy::PyArray1::from_slice(py, u)))?;
        let v: numpy::PyReadonlyArray1<'_, f64> = out.extract(py)?;
        let v = v.as_array();
        if v.len() != self.nx {
            return Err(bad(
                "f",
                format!("expected f(x, u) to return {} numbers, found {}", self.nx, v.len()),
            ));
        }
        dx.iter_mut().zip(v.iter()).for_each(|(d, s)| *d = *s);
        Ok(())
    }

    /// `jacobians(x, u)` into `a` (`nx x nx`) and `b` (`nx x nu`), column-major.
    fn call_jacobians(&self, py: Python<'_>, x: &[f64], u: &[f64], a: &mut [f64], b: &mut [f64]) -> PyResult<()> {
        let out = self
            .jacobians
            .call1(py, (numpy::PyArray1::from_slice(py, x), numpy::PyArray1::from_slice(py, u)))?;
        let (ja, jb): (PyReadonlyArray2<'_, f64>, PyReadonlyArray2<'_, f64>) = out.extract(py)?;
        let (ma, mb) = (matrix_of(&ja), matrix_of(&jb));
        if (ma.rows, ma.cols) != (self.nx, self.nx) || (mb.rows, mb.cols) != (self.nx, self.nu) {
            return Err(bad(
                "jacobians",
                format!(
                    "expected jacobians(x, u) to return (A, B) of shapes ({0}, {0}) and ({0}, {1}), found ({2}, {3}) and ({4}, {5})",
                    self.nx, self.nu, ma.rows, ma.cols, mb.rows, mb.cols
                ),
            ));
        }
        a.copy_from_slice(&ma.data);
        b.copy_from_slice(&mb.data);
        Ok(())
    }
}

impl PyField {
    /// `hessian(x, u, w, dx, du)` added to `hx` (`nx`) and `hu` (`nu`).
    #[allow(clippy::too_many_arguments)]
    fn call_hessian(&self, py: Python<'_>, hessian: &Py<PyAny>, at: [&[f64]; 5], hx: &mut [f64], hu: &mut [f64]) -> PyResult<()> {
        let [x, u, w, dx, du] = at.map(|v| numpy::PyArray1::from_slice(py, v));
        let out = hessian.call1(py, (x, u, w, dx, du))?;
        let (a, b): (numpy::PyReadonlyArray1<'_, f64>, numpy::PyReadonlyArray1<'_, f64>) = out.extract(py)?;
        let (a, b) = (a.as_array(), b.as_array());
        if a.len() != self.nx || b.len() != self.nu {
            return Err(bad(
                "hessian",
                format!(
                    "expected hessian(x, u, w, dx, du) to return (hx, hu) of {} and {} numbers, found {} and {}",
                    self.nx,
                    self.nu,
                    a.len(),
                    b.len()
                ),
            ));
        }
        hx.iter_mut().zip(a.iter()).for_each(|(h, v)| *h += v);
        hu.iter_mut().zip(b.iter()).for_each(|(h, v)| *h += v);
        Ok(())
    }
}

impl VectorField for PyField {
    fn nx(&self) -> usize {
        self.nx
    }

    fn nu(&self) -> usize {
        self.nu
    }

    fn derivative(&self, x: &[f64], u: &[f64], dx: &mut [f64]) {
        if !self.failed() {
            if let Err(e) = Python::attach(|py| self.call_f(py, x, u, dx)) {
                self.keep(e);
            }
        }
        if self.failed() {
            dx.fill(f64::NAN);
        }
    }

    fn jacobians(&self, x: &[f64], u: &[f64], dx: &mut [f64], a: &mut [f64], b: &mut [f64]) {
        self.derivative(x, u, dx);
        if !self.failed() {
            if let Err(e) = Python::attach(|py| self.call_jacobians(py, x, u, a, b)) {
                self.keep(e);
            }
        }
        if self.failed() {
            a.fill(f64::NAN);
            b.fill(f64::NAN);
        }
    }

    fn second_order(&self) -> bool {
        self.hessian.is_some()
    }

    fn second_derivative_product(&self, x: &[f64], u: &[f64], w: &[f64], dx: &[f64], du: &[f64], hx: &mut [f64], hu: &mut [f64]) {
        if let (Some(h), false) = (&self.hessian, self.failed()) {
            if let Err(e) = Python::attach(|py| self.call_hessian(py, h, [x, u, w, dx, du], hx, hu)) {
                self.keep(e);
            }
        }
        if self.failed() {
            hx.fill(f64::NAN);
            hu.fill(f64::NAN);
        }
    }
}

/// The largest relative difference this module accepts between a user's Jacobians and
/// central differences of the integrator's step at construction (round-off of the
/// differences is about 1e-10 at the step used, so 1e-5 passes every right Jacobian
/// and fails a wrong entry of any visible size).
const JACOBIAN_TOLERANCE: f64 = 1e-5;

/// A problem's cost, grid and starts on a nonlinear plant given from Python (RK4 over
/// the problem's step).
#[pyclass(frozen, name = "Nonlinear", module = "trajbench._native")]
struct Nonlinear {
    core: Arc<Core>,
    plant: Arc<dyn Dynamics>,
    error: Arc<Mutex<Option<PyErr>>>,
}

impl Nonlinear {
    /// `Err` with the callbacks' kept error, if any (and clears it).
    fn raise_kept(&self) -> PyResult<()> {
        match self.error.lock().ok().and_then(|mut e| e.take()) {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }

    fn dynamics(&self) -> Arc<dyn Dynamics> {
        self.plant.clone()
    }

    /// Runs an open-loop method (`run`, watching `token`) off Python's thread
    /// ([`interruptible`]), raises the callbacks' kept error or the run's, and returns
    /// the dict every open-loop method has: interrupted, J, inputs, states (rows per grid
    /// point), iterations, termination; with the result for the method's own entries.
    fn open_loop_dict<'py>(
        &self,
        py: Python<'py>,
        token: &StopToken,
        run: impl FnOnce() -> trajbench::Result<trajbench::baseline::OpenLoopResult> + Send,
    ) -> PyResult<(Bound<'py, PyDict>, trajbench::baseline::OpenLoopResult)> {
        let (r, interrupted) = interruptible(py, token, run)?;
        self.raise_kept()?;
        let r = r.map_err(err)?;
        let d = PyDict::new(py);
        d.set_item("interrupted", interrupted)?;
        d.set_item("J", r.cost)?;
        d.set_item("inputs", rows_of(py, &r.inputs))?;
        d.set_item("states", rows_of(py, &r.states))?;
        d.set_item("iterations", r.iterations)?;
        d.set_item("termination", &r.termination)?;
        d.set_item("rounding", r.rounding)?;
        Ok((d, r))
    }

    fn feedback(&self, start: Option<usize>) -> PyResult<trajbench::objective::NonlinearFeedback> {
        self.core.nonlinear_feedback(self.dynamics(), start).map_err(err)
    }

    fn gain(&self, k: &PyReadonlyArray2<'_, f64>) -> PyResult<ColMat> {
        let k = matrix_of(k);
        self.core.check_gain(&k, "K").map_err(err)?;
        Ok(k)
    }
}

#[pymethods]
impl Nonlinear {
    /// The plant `dx/dt = f(x, u)` with `jacobians(x, u) = (df/dx, df/du)` (and,
    /// optionally, `hessian(x, u, w, dx, du)`, its second derivatives contracted with
    /// `w` along `(dx, du)`) in place of `problem`'s own, stepped by RK4 in `substeps`
    /// substeps of the problem's grid step. The Jacobians (and second derivatives) are
    /// checked against central differences at the equilibrium and at the first design
    /// start.
    #[new]
    #[pyo3(signature = (problem, f, jacobians, substeps=1, hessian=None))]
    fn new(
        py: Python<'_>,
        problem: &Problem,
        f: Py<PyAny>,
        jacobians: Py<PyAny>,
        substeps: usize,
        hessian: Option<Py<PyAny>>,
    ) -> PyResult<Self> {
        let core = problem.core.clone();
        let error = Arc::new(Mutex::new(None));
        let field = PyField {
            nx: core.nx(),
            nu: core.nu(),
            f,
            jacobians,
            hessian,
            error: error.clone(),
        };
        let plant: Arc<dyn Dynamics> = Arc::new(Rk4::new(field, core.step, substeps).map_err(err)?);
        let nl = Nonlinear { core, plant, error };
        // Sizes, step, structure and horizon, checked before any call of f.
        nl.feedback(None)?;
        let mut points = vec![(nl.core.x_e.clone(), nl.core.u_e.clone())];
        if let Some(x0) = nl.core.starts.first() {
            points.push((x0.clone(), nl.core.u_e.clone()));
        }
        for (x, u) in points {
            let plant = nl.plant.clone();
            let (xs, us) = (x.clone(), u.clone());
            let worst = py.detach(move || jacobian_error(plant.as_ref(), &xs, &us, 1e-6));
            nl.raise_kept()?;
            if worst.is_nan() || worst > JACOBIAN_TOLERANCE {
                return Err(bad(
                    "jacobians",
                    format!(
                        "expected the Jacobians of f: the integrator's step differs from its central differences by {worst:.1e} (relative) at x = {x:?}, u = {u:?}"
                    ),
                ));
            }
            if nl.plant.second_order() {
                // A fixed adjoint with entries of both signs and several sizes.
                let lambda: Vec<f64> = (0..nl.core.nx()).map(|i| 1.0 - 0.37 * i as f64).collect();
                let plant = nl.plant.clone();
                let (xs, us) = (x.clone(), u.clone());
                let worst = py.detach(move || second_derivative_error(plant.as_ref(), &xs, &us, &lambda, 1e-5));
                nl.raise_kept()?;
                if worst.is_nan() || worst > JACOBIAN_TOLERANCE {
                    return Err(bad(
                        "hessian",
                        format!(
                            "expected the second derivatives of f: the integrator's differ from central differences of its Jacobians by {worst:.1e} (relative) at x = {x:?}, u = {u:?}"
                        ),
                    ));
                }
            }
        }
        Ok(nl)
    }

    /// The problem's own nonlinear plant, its file's `[dynamics]` (formulas with exact
    /// derivatives, under RK4).
    #[staticmethod]
    fn of_file(problem: &Problem) -> PyResult<Self> {
        let core = problem.core.clone();
        let plant = core.nonlinear_plant("Problem.nonlinear() without f").map_err(err)?;
        let nl = Nonlinear {
            core,
            plant,
            error: Arc::new(Mutex::new(None)),
        };
        nl.feedback(None)?;
        Ok(nl)
    }

    /// Mean J_h over the design starts (or start `start`) and each start's J_h.
    #[pyo3(signature = (k, start=None))]
    fn evaluate(&self, py: Python<'_>, k: PyReadonlyArray2<'_, f64>, start: Option<usize>) -> PyResult<(f64, Vec<f64>)> {
        let gain = self.gain(&k)?;
        let fb = self.feedback(start)?;
        let b = py.detach(|| fb.breakdown(&gain));
        self.raise_kept()?;
        Ok((b.total, b.starts.iter().map(|e| e.total).collect()))
    }

    /// J_h and dJ/dK over every entry of K (masked ones included, as `Problem.gradient`).
    #[pyo3(signature = (k, start=None))]
    fn gradient<'py>(
        &self,
        py: Python<'py>,
        k: PyReadonlyArray2<'py, f64>,
        start: Option<usize>,
    ) -> PyResult<(f64, Bound<'py, PyArray2<f64>>)> {
        let gain = self.gain(&k)?;
        let fb = self.feedback(start)?;
        let mut g = ColMat::zeros(gain.rows, gain.cols);
        let j = py.detach(|| fb.cost_and_full_gradient(&gain, &mut g));
        self.raise_kept()?;
        Ok((j, array(py, &g)))
    }

    /// The closed loop from design start `start`: states (steps+1, nx), inputs (steps+1, nu).
    fn simulate<'py>(&self, py: Python<'py>, k: PyReadonlyArray2<'py, f64>, start: usize) -> PyResult<StatesInputs<'py>> {
        let gain = self.gain(&k)?;
        let fb = self.feedback(Some(start))?;
        let mut t = py.detach(|| fb.trajectories(&gain));
        self.raise_kept()?;
        let t = t.pop().ok_or_else(|| Error::new_err("no trajectory"))?;
        Ok((rows_of(py, &t.states), rows_of(py, &t.inputs)))
    }

    /// A static gain designed on the plant from `init` (an array; under the problem's
    /// mask, its free entries): method, cost-change
    /// rule and tolerance, gradient tolerance and iteration limit as `synthesize`'s.
    #[pyo3(signature = (init, method="bfgs", start=None, tol=1e-10, rule="rel", gradient_tol=0.0, max_iter=10_000))]
    #[allow(clippy::too_many_arguments)]
    fn synthesize<'py>(
        &self,
        py: Python<'py>,
        init: PyReadonlyArray2<'py, f64>,
        method: &str,
        start: Option<usize>,
        tol: f64,
        rule: &str,
        gradient_tol: f64,
        max_iter: u64,
    ) -> PyResult<Bound<'py, PyDict>> {
        let k0 = self.gain(&init)?;
        let method: Method = method.parse().map_err(|m: String| bad("method", m))?;
        let rule: trajbench::solvers::StopRule = rule.parse().map_err(|m: String| bad("rule", m))?;
        let token = StopToken::new();
        let settings = trajbench::solvers::Settings::new(rule, tol)
            .and_then(|s| s.with_gradient_tolerance(gradient_tol))
            .and_then(|s| s.with_max_iter(max_iter))
            .map_err(|e| bad("settings", e.to_string()))?
            .with_stop(token.clone());
        let fb = self.feedback(start)?;
        // A second-order method on a plant (or cost) without its products is refused
        // here, not after its first iteration.
        let curvature = match method {
            Method::NewtonTr => Some(trajbench::cost::Curvature::Exact),
            Method::GaussNewton => Some(trajbench::cost::Curvature::GaussNewton),
            _ => None,
        };
        if let Some(c) = curvature {
            fb.check_curvature(c).map_err(err)?;
        }
        let (out, interrupted) = interruptible(py, &token, || {
            trajbench::solvers::minimize(&fb, method, fb.params(&k0), &settings, &mut |_| {})
        })?;
        self.raise_kept()?;
        let out = out.map_err(err)?;
        let d = PyDict::new(py);
        d.set_item("interrupted", interrupted)?;
        d.set_item("K", array(py, &fb.gain(&out.params)))?;
        d.set_item("J", out.cost)?;
        d.set_item("gradient_norm", out.gradient_norm)?;
        d.set_item("iterations", out.iterations)?;
        d.set_item("termination", out.termination.name())?;
        d.set_item("seconds", out.seconds)?;
        d.set_item("log", log_columns(py, &out.log)?)?;
        Ok(d)
    }

    /// `(J, H V)`: the Hessian of J_h at K times the direction V over every entry of K
    /// (nu, ny), exact (the plant's second derivatives, given as `hessian`) or, with
    /// `gauss_newton`, the Gauss-Newton model's.
    #[pyo3(signature = (k, v, start=None, gauss_newton=false))]
    fn hessian_product<'py>(
        &self,
        py: Python<'py>,
        k: PyReadonlyArray2<'py, f64>,
        v: PyReadonlyArray2<'py, f64>,
        start: Option<usize>,
        gauss_newton: bool,
    ) -> PyResult<(f64, Bound<'py, PyArray2<f64>>)> {
        use trajbench::cost::Curvature;
        let (gain, direction) = (self.gain(&k)?, self.gain(&v)?);
        let fb = self.feedback(start)?;
        let curvature = if gauss_newton { Curvature::GaussNewton } else { Curvature::Exact };
        let mut out = ColMat::zeros(gain.rows, gain.cols);
        let j = py.detach(|| fb.hessian_product_full(&gain, &direction, curvature, &mut out));
        self.raise_kept()?;
        Ok((j.map_err(err)?, array(py, &out)))
    }

    /// What gain K is on the plant (as `Problem.certify`): gradient, Hessian eigenvalues
    /// on the non-flat entries, verdict. Needs the plant's second derivatives.
    #[pyo3(signature = (k, start=None, gradient_tol=1e-6, first_gradient=None))]
    fn certify<'py>(
        &self,
        py: Python<'py>,
        k: PyReadonlyArray2<'py, f64>,
        start: Option<usize>,
        gradient_tol: f64,
        first_gradient: Option<f64>,
    ) -> PyResult<Bound<'py, PyAny>> {
        use trajbench::studies::certificate::Hessian;
        let gain = self.gain(&k)?;
        let fb = self.feedback(start)?;
        let token = StopToken::new();
        let stop = token.clone();
        let (v, interrupted) = interruptible(py, &token, move || -> trajbench::Result<serde_json::Value> {
            let c = trajbench::synthesis::certify_nonlinear(&fb, &gain, first_gradient, gradient_tol, Hessian::Always, &stop)?;
            Ok(serde_json::to_value(&c)?)
        })?;
        self.raise_kept()?;
        certificate_or_interrupt(py, v, interrupted)
    }

    /// Single shooting on the plant from zero input deviations at design start `start`
    /// (`trajbench openloop --method shooting`): L-BFGS (`solver`) over the inputs, or over
    /// the Riccati coordinates of the problem's linear plant closed around this plant
    /// (`coordinates="riccati"`). `tol` and `rule` default to the command's (the
    /// stationary rule at 1e-8). J, inputs and states, iterations, termination.
    #[pyo3(signature = (start=0, tol=None, max_iter=20_000, solver="lbfgs-inplace", coordinates="inputs", rule=None))]
    #[allow(clippy::too_many_arguments)]
    fn shooting<'py>(
        &self,
        py: Python<'py>,
        start: usize,
        tol: Option<f64>,
        max_iter: u64,
        solver: &str,
        coordinates: &str,
        rule: Option<&str>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let method: Method = solver.parse().map_err(|m: String| bad("solver", m))?;
        let token = StopToken::new();
        let default = trajbench::baseline::shooting_settings().map_err(err)?;
        let rule = match rule {
            Some(r) => r.parse().map_err(|m: String| bad("rule", m))?,
            None => default.rule(),
        };
        let st = trajbench::solvers::Settings::new(rule, tol.unwrap_or(default.tolerance()))
            .and_then(|s| s.with_max_iter(max_iter))
            .and_then(|s| s.with_memory(default.memory()))
            .map_err(|e| bad("settings", e.to_string()))?
            .with_stop(token.clone());
        let ol = self.core.nonlinear_open_loop(self.dynamics(), start).map_err(err)?;
        let ol = match coordinates.parse().map_err(|m: String| bad("coordinates", m))? {
            ShootingCoordinates::Inputs => ol,
            ShootingCoordinates::Riccati => {
                if method.second_order() {
                    return Err(bad("coordinates", format!("{method} takes the inputs themselves (`inputs`)")));
                }
                ol.with_riccati_coordinates(self.core.riccati_coordinates().map_err(err)?)
                    .map_err(err)?
            }
        };
        let n = trajbench::objective::Objective::dim(&ol);
        let (d, _) = self.open_loop_dict(py, &token, || trajbench::baseline::shooting_through(&ol, vec![0.0; n], method, &st))?;
        Ok(d)
    }

    /// Direct transcription on the plant (SQP on states and inputs, Clarabel for the
    /// QPs) from zero input deviations at design start `start`: J, inputs and states
    /// (rows per grid point; the states simulated from the inputs), iterations,
    /// termination and the largest dynamics defect of its own states.
    #[pyo3(signature = (start=0, tol=1e-12, max_iter=trajbench::baseline::TRANSCRIPTION_MAX_ITER))]
    fn transcription<'py>(&self, py: Python<'py>, start: usize, tol: f64, max_iter: u64) -> PyResult<Bound<'py, PyDict>> {
        use trajbench::baseline::{transcription_through, Transcription, TranscriptionSettings};
        let token = StopToken::new();
        let st = TranscriptionSettings::default()
            .with_tolerance(tol)
            .and_then(|s| s.with_max_iter(max_iter))
            .map_err(|e| bad("settings", e.to_string()))?
            .with_stop(token.clone());
        let ol = self.core.nonlinear_open_loop(self.dynamics(), start).map_err(err)?;
        let t = Transcription::through(&self.core, start, self.dynamics()).map_err(err)?;
        let n = trajbench::objective::Objective::dim(&ol);
        let (d, r) = self.open_loop_dict(py, &token, || transcription_through(&t, &ol, vec![0.0; n], &st))?;
        d.set_item("max_dynamics_violation", r.max_dynamics_violation)?;
        Ok(d)
    }

    /// DDP from zero input deviations at design start `start`: iLQR (`hessian` =
    /// `gauss-newton`) or DDP proper (`exact`, the plant's second derivatives). J,
    /// inputs and states (rows per grid point), and the time-varying gains (steps+1,
    /// nu, nx).
    #[pyo3(signature = (start=0, tol=trajbench::baseline::DDP_TOLERANCE, max_iter=trajbench::baseline::OPEN_LOOP_MAX_ITER, hessian="gauss-newton"))]
    fn ddp<'py>(&self, py: Python<'py>, start: usize, tol: f64, max_iter: u64, hessian: &str) -> PyResult<Bound<'py, PyDict>> {
        let curvature: trajbench::cost::Curvature = hessian.parse().map_err(|m: String| bad("hessian", m))?;
        let token = StopToken::new();
        let st = trajbench::baseline::DdpSettings::new(tol, max_iter, curvature)
            .map_err(|e| bad("settings", e.to_string()))?
            .with_stop(token.clone());
        let ol = self.core.nonlinear_open_loop(self.dynamics(), start).map_err(err)?;
        let n = trajbench::objective::Objective::dim(&ol);
        let (d, r) = self.open_loop_dict(py, &token, || trajbench::baseline::ddp_through(&ol, vec![0.0; n], &st))?;
        if let Some(p) = &r.policy {
            let (nu, nx, m) = (r.inputs.rows, r.states.rows, r.states.cols);
            let g = numpy::ndarray::Array3::from_shape_fn((m, nu, nx), |(k, i, j)| p.gain(k)[i + j * nu]);
            d.set_item("gains", g.into_pyarray(py))?;
        }
        Ok(d)
    }
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Problem>()?;
    m.add_class::<Nonlinear>()?;
    m.add("Error", m.py().get_type::<Error>())?;
    Ok(())
}
