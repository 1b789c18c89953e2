//! `flexlab._native`: the native half of the Python package `flexlab` (python/flexlab/ is
//! the other half, the functions a user calls). Each function runs what the matching
//! `flexlab` command runs, through the same library calls, and returns what its `--json`
//! prints as JSON text (the Python side parses it), or a table:
//!
//! - [`replay`]: `flexlab replay` of one session, the rows as an [`ArrowStream`] (the
//!   columns, types and units of `replay --out`'s Parquet file, `flexlab_export`'s one
//!   column builder) and the report of `replay --json`;
//! - [`identify`]: `flexlab identify` (`--json`'s identification, optionally `params.toml`);
//! - [`inspect`]: `flexlab inspect --json`.
//!
//! Errors are `flexlab.FlexlabError` with the CLI's message (the cause chain joined by
//! `: `, as `flexlab` prints it after `error: `). The GIL is released while Rust works.

use std::ffi::CStr;
use std::path::PathBuf;

use flexlab_estimators::axis_id::FrictionChoice;
use flexlab_estimators::state_observer::ObserverVariant;
use flexlab_export::ArrowTable;
use flexlab_pipeline::identify::AxisOptions;
use flexlab_replay::outputs::replay_to_arrow;
use flexlab_replay::params::{check_params_rig, load_params};
use flexlab_replay::session::ReplayOptions;
use pyo3::create_exception;
use pyo3::exceptions::PyException;
use pyo3::prelude::*;
use pyo3::types::PyCapsule;

create_exception!(
    _native,
    FlexlabError,
    PyException,
    "An error of flexlab, with the message the `flexlab` command prints."
);

use flexlab_replay::error_chain;

fn py_err(e: anyhow::Error) -> PyErr {
    FlexlabError::new_err(error_chain(&e))
}

fn json(value: &impl serde::Serialize) -> anyhow::Result<String> {
    Ok(serde_json::to_string(value)?)
}

/// A table handed to Python through the Arrow PyCapsule interface
/// (`__arrow_c_stream__`): `pyarrow.table(s)`, `polars.from_arrow(s)` take its buffers as
/// they are. Each call exports the whole table again (the batches are shared, not copied).
#[pyclass(frozen, module = "flexlab._native")]
pub struct ArrowStream {
    table: ArrowTable,
}

/// The C stream in a capsule: moved out by the consumer (which sets its `release` to
/// null), else released when the capsule is collected (polars_arrow's `Drop`).
#[repr(transparent)]
struct Stream {
    _stream: polars_arrow::ffi::ArrowArrayStream,
}

// SAFETY: the stream's private data (boxed Arrow arrays, reference-counted buffers) is
// owned by the stream alone and is `Send`; the raw pointers are its own.
unsafe impl Send for Stream {}

const STREAM_CAPSULE: &CStr = c"arrow_array_stream";

#[pymethods]
impl ArrowStream {
    /// The Arrow PyCapsule interface: a capsule named `arrow_array_stream`. A requested
    /// schema other than the table's own is not offered (the consumer casts).
    #[pyo3(signature = (requested_schema=None))]
    fn __arrow_c_stream__<'py>(
        &self,
        py: Python<'py>,
        requested_schema: Option<Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyCapsule>> {
        let _ = requested_schema;
        let stream = Stream {
            _stream: self.table.to_c_stream(),
        };
        PyCapsule::new_with_value(py, stream, STREAM_CAPSULE)
    }

    /// Rows in the table.
    #[getter]
    fn num_rows(&self) -> usize {
        self.table.num_rows()
    }

    fn __len__(&self) -> usize {
        self.table.num_rows()
    }
}

/// `flexlab replay FILE [--params P] [--observer O] [--convergence C]`, in memory: the
/// rows (None when no sample was replayed) and the report as JSON text (one element of
/// `flexlab replay --json`'s list).
#[pyfunction]
#[pyo3(signature = (path, params=None, observer=None, convergence=1.0))]
fn replay(
    py: Python<'_>,
    path: PathBuf,
    params: Option<PathBuf>,
    observer: Option<String>,
    convergence: f64,
) -> PyResult<(Option<ArrowStream>, String)> {
    py.detach(|| -> anyhow::Result<_> {
        let observer: Option<ObserverVariant> = match &observer {
            Some(s) => Some(s.parse().map_err(|e| anyhow::anyhow!("{e}"))?),
            None => None,
        };
        if !(convergence.is_finite() && convergence >= 0.0) {
            anyhow::bail!("convergence {convergence}: a time must be finite and >= 0 s");
        }
        let loaded = params.as_deref().map(load_params).transpose()?;
        if let (Some(p), Some(file)) = (&loaded, &params) {
            check_params_rig(p, file, std::slice::from_ref(&path))?;
        }
        let opts = ReplayOptions {
            params: loaded,
            observer,
            convergence_time: convergence,
            window: 64,
        };
        let (report, table) = replay_to_arrow(&path, &opts)?;
        let job = flexlab_report::runs::ReplayJob {
            file: path.display().to_string(),
            sweep: None,
            report,
            view: None,
        };
        Ok((table.map(|table| ArrowStream { table }), json(&job)?))
    })
    .map_err(py_err)
}

/// `flexlab identify FILES… [--validate V…] [--friction F] [--cutoff HZ]
/// [--no-tune-noise] [-o OUT]`: the identification as JSON text (`--json`'s), and the
/// skipped files (file, experiment); `params.toml` written to `out` when given.
#[pyfunction]
#[pyo3(signature = (paths, validate=Vec::new(), friction=None, cutoff=None, tune_noise=true, out=None))]
fn identify(
    py: Python<'_>,
    paths: Vec<PathBuf>,
    validate: Vec<PathBuf>,
    friction: Option<&str>,
    cutoff: Option<f64>,
    tune_noise: bool,
    out: Option<PathBuf>,
) -> PyResult<(String, Vec<(String, String)>)> {
    // None: the rig file's `friction`, else the Wald test's choice (as the CLI).
    let friction = friction
        .map(str::parse::<FrictionChoice>)
        .transpose()
        .map_err(FlexlabError::new_err)?;
    py.detach(|| -> anyhow::Result<_> {
        if let Some(c) = cutoff {
            if !(c.is_finite() && c > 0.0) {
                anyhow::bail!("--cutoff {c}: a corner frequency must be finite and > 0 Hz");
            }
        }
        let opts = AxisOptions {
            friction,
            cutoff_hz: cutoff,
        };
        let (id, skipped) =
            flexlab_report::identify::identify_and_tune(&paths, &validate, &opts, tune_noise)?;
        if let Some(out) = &out {
            let names: Vec<String> = paths.iter().map(|f| f.display().to_string()).collect();
            let text = flexlab_replay::identify::params_toml(&id, &names)?;
            std::fs::write(out, text)
                .map_err(|e| anyhow::anyhow!("writing {}: {e}", out.display()))?;
        }
        Ok((json(&id)?, skipped))
    })
    .map_err(py_err)
}

/// `flexlab inspect --json FILE`: what the session holds, as JSON text.
#[pyfunction]
fn inspect(py: Python<'_>, path: PathBuf) -> PyResult<String> {
    py.detach(|| -> anyhow::Result<_> {
        let info = flexlab_report::inspect::inspect(&path)?;
        json(&info)
    })
    .map_err(py_err)
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("FlexlabError", m.py().get_type::<FlexlabError>())?;
    m.add_class::<ArrowStream>()?;
    m.add_function(wrap_pyfunction!(replay, m)?)?;
    m.add_function(wrap_pyfunction!(identify, m)?)?;
    m.add_function(wrap_pyfunction!(inspect, m)?)?;
    Ok(())
}
