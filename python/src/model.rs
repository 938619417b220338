//! `uvtrack.build_model` and `uvtrack.Model`: [`uvtrack::model`] from Python.

use crate::arrays;
use crate::{detached, py_err};
use numpy::ndarray::Array3;
use numpy::{IntoPyArray, PyArrayDyn, PyArrayMethods, PyUntypedArray, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyTuple;
use std::path::PathBuf;
use uvtrack::model::pca::{Pca, Selection};
use uvtrack::model::procrustes::Align;
use uvtrack::model::{build, fit_shape, load_corresponded, BuildOptions, Corresponded, ShapeModel};

/// Fraction of the variance the kept modes explain when `components` is not given (the
/// CLI's default, `uvtrack model --variance 0.98`).
const DEFAULT_VARIANCE: f64 = 0.98;

/// (V, 3) points from a float32 or float64 array, finite, named `name` in errors.
fn points3(name: &str, obj: &Bound<'_, PyAny>) -> PyResult<Vec<[f32; 3]>> {
    let a = obj.cast::<PyUntypedArray>().map_err(|_| {
        PyValueError::new_err(format!("{name}: expected a numpy array of shape (V, 3)"))
    })?;
    let shape = a.shape().to_vec();
    if shape.len() != 2 || shape[1] != 3 || shape[0] == 0 {
        return Err(PyValueError::new_err(format!(
            "{name}: shape {shape:?}, expected (V, 3) with V > 0"
        )));
    }
    let flat: Vec<f32> = if let Ok(f) = obj.cast::<PyArrayDyn<f32>>() {
        f.readonly().as_array().iter().copied().collect()
    } else if let Ok(d) = obj.cast::<PyArrayDyn<f64>>() {
        d.readonly().as_array().iter().map(|&x| x as f32).collect()
    } else {
        return Err(PyValueError::new_err(format!(
            "{name}: dtype {}, expected float32 or float64",
            a.dtype()
        )));
    };
    if let Some(i) = flat.iter().position(|x| !x.is_finite()) {
        return Err(PyValueError::new_err(format!(
            "{name}: vertex {} is not finite",
            i / 3
        )));
    }
    Ok(flat.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect())
}

/// (F, 3) vertex indices below `n` from an int64 array (the Python side converts).
fn faces(obj: &Bound<'_, PyAny>, n: usize) -> PyResult<Vec<[u32; 3]>> {
    let a = obj
        .cast::<PyArrayDyn<i64>>()
        .map_err(|_| PyValueError::new_err("faces: expected an integer array of shape (F, 3)"))?;
    let shape = a.shape().to_vec();
    if shape.len() != 2 || shape[1] != 3 {
        return Err(PyValueError::new_err(format!(
            "faces: shape {shape:?}, expected (F, 3)"
        )));
    }
    let v: Vec<i64> = a.readonly().as_array().iter().copied().collect();
    if let Some(i) = v.iter().position(|&i| i < 0 || i as usize >= n) {
        return Err(PyValueError::new_err(format!(
            "faces: face {} has vertex index {}, the meshes have {n} vertices",
            i / 3,
            v[i]
        )));
    }
    Ok(v.chunks_exact(3)
        .map(|c| [c[0] as u32, c[1] as u32, c[2] as u32])
        .collect())
}

fn align(name: &str) -> PyResult<Align> {
    Align::from_name(name).ok_or_else(|| {
        PyValueError::new_err(format!(
            "align {name:?}: expected \"procrustes\", \"rigid\" or \"none\""
        ))
    })
}

/// A morphable shape model: mean shape and principal components of corresponded meshes.
#[pyclass(module = "uvtrack", frozen)]
pub struct Model {
    inner: ShapeModel,
}

#[pymethods]
impl Model {
    /// The mean shape, (V, 3) float32 (in the model's aligned frame).
    #[getter]
    fn mean<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        arrays::rows(py, &self.inner.mean())
    }

    /// The kept modes, (K, V, 3) float32, orthonormal as (K, 3V) rows.
    #[getter]
    fn components<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let (k, v) = (self.inner.modes(), self.inner.vertices());
        let flat: Vec<f32> = self
            .inner
            .pca
            .components
            .iter()
            .flatten()
            .copied()
            .collect();
        let a = Array3::from_shape_vec((k, v, 3), flat)
            .map_err(|e| PyValueError::new_err(e.to_string()))?;
        Ok(a.into_pyarray(py).into_any())
    }

    /// Standard deviation of the training shapes along each kept mode, (K,) float32.
    #[getter]
    fn stddev<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        arrays::vector(
            py,
            self.inner.pca.stddev().iter().map(|&s| s as f32).collect(),
        )
    }

    /// Share of the total variance each kept mode explains, (K,) float64.
    #[getter]
    fn explained<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        let mut r = self.inner.pca.explained_ratio();
        r.truncate(self.inner.modes());
        arrays::vector(py, r)
    }

    /// The triangles shared by the meshes, (F, 3) uint32 (empty when built from arrays
    /// without `faces`).
    #[getter]
    fn faces<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        arrays::rows(py, &self.inner.faces)
    }

    /// How meshes are aligned before projection: "procrustes", "rigid" or "none".
    #[getter]
    fn align(&self) -> &'static str {
        self.inner.align.name()
    }

    /// sample(coefficients) -> (V, 3) float32
    ///
    /// The shape for `coefficients` in standard deviations of each mode, mode 1 first
    /// (fewer than K: the others are 0), in the model's frame.
    fn sample<'py>(&self, py: Python<'py>, coefficients: Vec<f64>) -> PyResult<Bound<'py, PyAny>> {
        if coefficients.len() > self.inner.modes() {
            return Err(PyValueError::new_err(format!(
                "{} coefficients, the model has {} modes",
                coefficients.len(),
                self.inner.modes()
            )));
        }
        let p = self.inner.sample(&coefficients).map_err(py_err)?;
        arrays::rows(py, &p)
    }

    /// project(vertices, components=None) -> (K,) float64
    ///
    /// The coefficients (standard deviations of each mode) that fit `vertices`, (V, 3) in
    /// the model's vertex order: the mesh is posed onto the model (as the model's `align`)
    /// and fitted with the first `components` modes (default all), as
    /// `uvtrack model project` does.
    #[pyo3(signature = (vertices, components=None))]
    fn project<'py>(
        &self,
        py: Python<'py>,
        vertices: &Bound<'py, PyAny>,
        components: Option<usize>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let p = points3("vertices", vertices)?;
        if p.len() != self.inner.vertices() {
            return Err(PyValueError::new_err(format!(
                "vertices: {} vertices, the model has {}",
                p.len(),
                self.inner.vertices()
            )));
        }
        let k = components
            .unwrap_or(self.inner.modes())
            .min(self.inner.modes());
        let m = &self.inner;
        let fit = detached(py, None, || {
            fit_shape(&m.pca, m.align, &p, k).map_err(py_err)
        })?;
        Ok(arrays::vector(py, fit.coeffs_sd))
    }

    /// save(path)
    ///
    /// Writes the model as `model.npz` at `path` (the file `uvtrack model sample DIR`
    /// reads as `DIR/model.npz`), atomically.
    fn save(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        let m = &self.inner;
        detached(py, None, || m.save_npz(&path).map_err(py_err))
    }

    fn __repr__(&self) -> String {
        format!(
            "<uvtrack.Model: {} vertices, {} modes, {} alignment>",
            self.inner.vertices(),
            self.inner.modes(),
            self.inner.align.name()
        )
    }

    fn __reduce__<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        let m = &self.inner;
        let ctor = py.import("uvtrack._uvtrack")?.getattr("model_from_state")?;
        let comps: Vec<f32> = m.pca.components.iter().flatten().copied().collect();
        let state = (
            m.align.name(),
            m.pca.dim,
            m.pca.samples,
            m.pca.mean.clone(),
            comps,
            m.pca.all_variances.clone(),
            m.pca.total_variance,
            arrays::rows(py, &m.faces)?,
            arrays::rows(py, &m.uvs)?,
            arrays::rows(py, &m.uv_faces)?,
        );
        PyTuple::new(py, [ctor.into_any(), state.into_pyobject(py)?.into_any()])
    }
}

/// Rows of 3 (or 2) values of an unpickled array.
fn state_rows<const N: usize, T: numpy::Element + Copy>(
    obj: &Bound<'_, PyAny>,
) -> PyResult<Vec<[T; N]>> {
    let a = obj
        .cast::<PyArrayDyn<T>>()
        .map_err(|_| PyValueError::new_err("model state: bad array"))?;
    let v: Vec<T> = a.readonly().as_array().iter().copied().collect();
    Ok(v.chunks_exact(N)
        .map(|c| std::array::from_fn(|i| c[i]))
        .collect())
}

/// Rebuilds a pickled `Model` (see `Model.__reduce__`).
#[pyfunction]
#[allow(clippy::too_many_arguments)]
pub fn model_from_state(
    align_name: &str,
    dim: usize,
    samples: usize,
    mean: Vec<f64>,
    components: Vec<f32>,
    all_variances: Vec<f64>,
    total_variance: f64,
    faces: &Bound<'_, PyAny>,
    uvs: &Bound<'_, PyAny>,
    uv_faces: &Bound<'_, PyAny>,
) -> PyResult<Model> {
    if dim == 0 || mean.len() != dim || !components.len().is_multiple_of(dim) {
        return Err(PyValueError::new_err("model state: inconsistent sizes"));
    }
    Ok(Model {
        inner: ShapeModel {
            align: align(align_name)?,
            pca: Pca {
                dim,
                samples,
                mean,
                components: components.chunks_exact(dim).map(<[f32]>::to_vec).collect(),
                all_variances,
                total_variance,
            },
            faces: state_rows::<3, u32>(faces)?,
            uvs: state_rows::<2, f32>(uvs)?,
            uv_faces: state_rows::<3, u32>(uv_faces)?,
            texture: None,
        },
    })
}

/// `uvtrack.build_model` (the native half): `meshes` are all paths or all (V, 3) arrays.
#[pyfunction]
#[pyo3(signature = (meshes, faces_arg, components, align_name))]
pub fn build_model(
    py: Python<'_>,
    meshes: Vec<Bound<'_, PyAny>>,
    faces_arg: Option<&Bound<'_, PyAny>>,
    components: Option<usize>,
    align_name: &str,
) -> PyResult<Model> {
    let selection = match components {
        Some(0) => return Err(PyValueError::new_err("components must be at least 1")),
        Some(k) => Selection::Count(k),
        None => Selection::Variance(DEFAULT_VARIANCE),
    };
    let opts = BuildOptions {
        align: align(align_name)?,
        selection,
        leave_one_out: false,
    };
    if meshes.len() < 2 {
        return Err(PyValueError::new_err(format!(
            "build_model needs at least 2 meshes, got {}",
            meshes.len()
        )));
    }
    let paths: Vec<Option<PathBuf>> = meshes
        .iter()
        .map(|m| {
            if m.cast::<PyUntypedArray>().is_ok() {
                None
            } else {
                m.extract::<PathBuf>().ok()
            }
        })
        .collect();
    let data = if paths.iter().all(Option::is_some) {
        let paths: Vec<PathBuf> = paths.into_iter().flatten().collect();
        let mut data = detached(py, None, || {
            load_corresponded(
                &paths,
                false,
                uvtrack::image::DEFAULT_MAX_PIXELS,
                uvtrack::mesh::DEFAULT_MAX_VERTICES,
                &|| {},
            )
            .map_err(py_err)
        })?;
        if let Some(f) = faces_arg {
            data.faces = faces(f, data.shapes[0].len())?;
        }
        data
    } else if paths.iter().all(Option::is_none) {
        let mut shapes = Vec::with_capacity(meshes.len());
        for (i, m) in meshes.iter().enumerate() {
            let p = points3(&format!("meshes[{i}]"), m)?;
            if let Some(first) = shapes.first().map(Vec::len) {
                if p.len() != first {
                    return Err(PyValueError::new_err(format!(
                        "meshes[{i}] has {} vertices, meshes[0] has {first}: the meshes must be corresponded",
                        p.len()
                    )));
                }
            }
            shapes.push(p);
        }
        let f = match faces_arg {
            Some(f) => faces(f, shapes[0].len())?,
            None => Vec::new(),
        };
        Corresponded {
            paths: (0..shapes.len())
                .map(|i| PathBuf::from(format!("meshes[{i}]")))
                .collect(),
            shapes,
            faces: f,
            uvs: Vec::new(),
            uv_faces: Vec::new(),
            textures: Vec::new(),
            inputs: Vec::new(),
        }
    } else {
        return Err(PyValueError::new_err(
            "meshes: give all paths or all (V, 3) arrays, not a mix",
        ));
    };
    let built = detached(py, None, || build(data, &opts, &|| {}).map_err(py_err))?;
    Ok(Model { inner: built.model })
}
