//! `uvtrack._uvtrack`: the native half of the `uvtrack` Python package.
//!
//! Thin glue: numpy arrays and Python values in, the library's public functions called with
//! the GIL released, numpy arrays and plain Python values out. The public Python API (names,
//! signatures, docstrings, the `Scan` and `Registration` classes) is in
//! `python/uvtrack/__init__.py`, which calls the functions here.
//!
//! Errors: a library error that names a missing file becomes `FileNotFoundError`, one about
//! bad parameters `ValueError`, every other `uvtrack.Error`. A panic never crosses into
//! Python: each call runs under `catch_unwind` and a panic becomes `uvtrack.Error`.

mod arrays;
mod model;
mod register;

use pyo3::exceptions::{PyException, PyFileNotFoundError, PyPermissionError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::panic::AssertUnwindSafe;
use std::path::PathBuf;
use uvtrack::flow::{estimate, FlowConfig, MeshSpec, Method};
use uvtrack::mesh::{load_scan as lib_load_scan, LoadOptions};

pyo3::create_exception!(
    uvtrack,
    Error,
    PyException,
    "An error of uvtrack: a malformed or unsupported file (the message names it), inputs that do not fit together, or a failed computation."
);

/// The Python exception for a library error.
pub(crate) fn py_err(e: uvtrack::Error) -> PyErr {
    let msg = e.to_string();
    match &e {
        uvtrack::Error::Io { source, .. } if source.kind() == std::io::ErrorKind::NotFound => {
            PyFileNotFoundError::new_err(msg)
        }
        uvtrack::Error::Io { source, .. }
            if source.kind() == std::io::ErrorKind::PermissionDenied =>
        {
            PyPermissionError::new_err(msg)
        }
        uvtrack::Error::Invalid(_) => PyValueError::new_err(msg),
        _ => Error::new_err(msg),
    }
}

/// The message of a caught panic.
pub(crate) fn panic_message(p: &(dyn std::any::Any + Send)) -> String {
    p.downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| p.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "unknown panic".into())
}

/// The error a panic becomes.
pub(crate) fn panic_err(p: &(dyn std::any::Any + Send)) -> PyErr {
    Error::new_err(format!(
        "internal error (a bug in uvtrack, please report it): {}",
        panic_message(p)
    ))
}

/// Runs `f` with the GIL released, on a pool of `threads` threads when given (else rayon's
/// global pool), turning a panic into `uvtrack.Error`.
pub(crate) fn detached<T: Send>(
    py: Python<'_>,
    threads: Option<usize>,
    f: impl FnOnce() -> PyResult<T> + Send,
) -> PyResult<T> {
    py.detach(|| {
        let run = AssertUnwindSafe(|| in_pool(threads, f));
        std::panic::catch_unwind(run).unwrap_or_else(|p| Err(panic_err(&*p)))
    })
}

/// Runs `f` on a rayon pool of `threads` threads, or on the global pool: on one of the
/// pool's workers either way, so that the parallel loops it starts fork and join locally
/// instead of each being injected from the calling thread and waited for.
pub(crate) fn in_pool<T: Send>(
    threads: Option<usize>,
    f: impl FnOnce() -> PyResult<T> + Send,
) -> PyResult<T> {
    match threads {
        None => rayon::scope(|_| f()),
        Some(0) => Err(PyValueError::new_err("threads must be at least 1")),
        Some(n) => rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .map_err(|e| Error::new_err(format!("cannot start {n} threads: {e}")))?
            .install(f),
    }
}

/// The method named `name`.
pub(crate) fn method(name: &str) -> PyResult<Method> {
    [Method::Laplacian, Method::Brox, Method::Hs, Method::Lk]
        .into_iter()
        .find(|m| m.name() == name)
        .ok_or_else(|| {
            PyValueError::new_err(format!(
                "method {name:?}: expected \"laplacian\", \"brox\", \"hs\" or \"lk\""
            ))
        })
}

/// Applies the `**params` of `flow` to `cfg`; unknown names raise `TypeError`.
fn flow_params(cfg: &mut FlowConfig, params: &Bound<'_, PyDict>) -> PyResult<Option<usize>> {
    let mut threads = None;
    let mut unknown = Vec::new();
    let vp = &mut cfg.variational;
    let lk = &mut cfg.lk;
    for (k, v) in params.iter() {
        let key: String = k.extract()?;
        let f = || arrays::option::<f32>(&key, &v);
        let u = || arrays::option::<usize>(&key, &v);
        match key.as_str() {
            "alpha" => vp.alpha = f()?,
            "gamma" => vp.gamma = f()?,
            "zeta" => vp.zeta = f()?,
            "epsilon" => vp.epsilon = f()?,
            "data_exponent" => vp.data_exponent = f()?,
            "normalise" => vp.normalise = f()?,
            "ratio" => {
                vp.ratio = f()?;
                lk.ratio = vp.ratio;
            }
            "min_size" => {
                vp.min_size = u()?;
                lk.min_size = vp.min_size;
            }
            "warps" => vp.warps = u()?,
            "inner" => vp.inner = u()?,
            "sor_iters" => vp.sor_iters = u()?,
            "omega" => vp.omega = f()?,
            "damping" => vp.damping = f()?,
            "presmooth" => vp.presmooth = f()?,
            "mesh_levels" => vp.mesh_levels = u()?,
            "median_radius" => {
                vp.median.radius = u()?;
                lk.median_radius = vp.median.radius;
            }
            "window_sigma" => lk.window_sigma = f()?,
            "iterations" => lk.iterations = u()?,
            "min_eigenvalue" => lk.min_eigenvalue = f()?,
            "spacing" => cfg.mesh = MeshSpec::Grid(f()?),
            "threads" => threads = Some(u()?),
            _ => unknown.push(key),
        }
    }
    arrays::refuse_unknown(
        "flow",
        &unknown,
        "alpha, gamma, zeta, epsilon, data_exponent, normalise, ratio, min_size, warps, inner, sor_iters, omega, damping, presmooth, mesh_levels, median_radius, window_sigma, iterations, min_eigenvalue, spacing, threads",
    )?;
    Ok(threads)
}

/// `uvtrack.flow`: the flow from `image1` to `image2`, (H, W, 2) float32.
#[pyfunction]
#[pyo3(signature = (image1, image2, method_name, points, triangles, params))]
fn flow<'py>(
    py: Python<'py>,
    image1: &Bound<'py, PyAny>,
    image2: &Bound<'py, PyAny>,
    method_name: &str,
    points: Option<&Bound<'py, PyAny>>,
    triangles: Option<&Bound<'py, PyAny>>,
    params: &Bound<'py, PyDict>,
) -> PyResult<Bound<'py, PyAny>> {
    let i1 = arrays::image("image1", image1)?;
    let i2 = arrays::image("image2", image2)?;
    if (i1.width, i1.height) != (i2.width, i2.height) {
        return Err(PyValueError::new_err(format!(
            "image1 is {}×{} (W×H), image2 is {}×{}: the images must have the same size",
            i1.width, i1.height, i2.width, i2.height
        )));
    }
    // a grey and a colour image are compared in grey, as the CLI does
    let (i1, i2) = if i1.channels != i2.channels {
        (i1.to_grey(), i2.to_grey())
    } else {
        (i1, i2)
    };
    let mut cfg = FlowConfig::new(method(method_name)?);
    let threads = flow_params(&mut cfg, params)?;
    if let (Some(p), Some(t)) = (points, triangles) {
        cfg.mesh = MeshSpec::Mesh(arrays::mesh2(p, t)?);
    }
    let (w, h) = (i1.width, i1.height);
    let out = detached(py, threads, move || {
        estimate(&i1, &i2, &cfg, &mut |_, _| {}).map_err(py_err)
    })?;
    arrays::flow_array(py, &out.flow.u, &out.flow.v, w, h)
}

/// `uvtrack.load_scan`: a mesh file's arrays (a dict for `uvtrack.Scan`).
#[pyfunction]
fn load_scan<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyDict>> {
    let scan = detached(py, None, || {
        lib_load_scan(&path, &LoadOptions::default()).map_err(py_err)
    })?;
    let d = PyDict::new(py);
    d.set_item("path", path.display().to_string())?;
    d.set_item("vertices", arrays::rows(py, scan.positions())?)?;
    d.set_item("faces", arrays::rows(py, scan.tris())?)?;
    d.set_item("uvs", arrays::rows(py, scan.uvs())?)?;
    d.set_item("uv_faces", arrays::rows(py, scan.uv_tris())?)?;
    let texture = match scan.texture() {
        Some(t) => Some(arrays::rgb8(py, t)?),
        None => None,
    };
    d.set_item("texture", texture)?;
    d.set_item(
        "texture_path",
        scan.texture_path().map(|p| p.display().to_string()),
    )?;
    Ok(d)
}

/// `uvtrack.load_image`: an image file as float32 in [0, 1], (H, W) or (H, W, 3).
#[pyfunction]
fn load_image<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyAny>> {
    let img = detached(py, None, || uvtrack::image::load(&path).map_err(py_err))?;
    arrays::image_array(py, &img)
}

/// `uvtrack.read_flo`: a Middlebury `.flo` file as (H, W, 2) float32.
#[pyfunction]
fn read_flo<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyAny>> {
    let f = detached(py, None, || {
        uvtrack::flow::Flow::read_flo(&path).map_err(py_err)
    })?;
    arrays::flow_array(py, &f.u, &f.v, f.width, f.height)
}

/// `uvtrack.flips`: the figures of `uvtrack flips --json PATH` as JSON text.
#[pyfunction]
#[pyo3(signature = (path, resolution, by_material))]
fn flips(py: Python<'_>, path: PathBuf, resolution: usize, by_material: bool) -> PyResult<String> {
    detached(py, None, || {
        let opts = LoadOptions {
            load_texture: false,
            ..LoadOptions::default()
        };
        let scan = lib_load_scan(&path, &opts).map_err(py_err)?;
        let params = uvtrack::uv::FlipParams {
            resolution,
            ..Default::default()
        };
        let groups =
            (by_material && !scan.face_materials().is_empty()).then(|| scan.face_materials());
        let report =
            uvtrack::uv::analyse_flips_by_group(scan.uvs(), scan.uv_tris(), groups, &params)
                .map_err(|e| Error::new_err(format!("{}: UV layout: {e}", path.display())))?;
        if report.degenerate == report.triangles {
            return Err(Error::new_err(format!(
                "{}: every one of the {} UV triangles is degenerate: there is no UV layout to check",
                path.display(),
                report.triangles
            )));
        }
        let v = uvtrack::uv::flips_json(&report, &path, &scan).map_err(py_err)?;
        Ok(v.to_string())
    })
}

/// The version of the Rust crate this module was built from.
fn version() -> &'static str {
    env!("CARGO_PKG_VERSION")
}

#[pymodule]
fn _uvtrack(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("Error", py.get_type::<Error>())?;
    m.add("__version__", version())?;
    m.add_function(wrap_pyfunction!(flow, m)?)?;
    m.add_function(wrap_pyfunction!(load_scan, m)?)?;
    m.add_function(wrap_pyfunction!(load_image, m)?)?;
    m.add_function(wrap_pyfunction!(read_flo, m)?)?;
    m.add_function(wrap_pyfunction!(flips, m)?)?;
    m.add_function(wrap_pyfunction!(register::register, m)?)?;
    m.add_function(wrap_pyfunction!(model::build_model, m)?)?;
    m.add_function(wrap_pyfunction!(model::model_from_state, m)?)?;
    m.add_class::<model::Model>()?;
    Ok(())
}
